//! The CSV dialect of EuRoC `data.csv` files, by hand (see the module docs of
//! [`super`] for the rules): `#` comment lines, blank lines, `\r\n`, a byte-order mark and
//! spaces around fields are accepted; every data row is checked.

use std::path::Path;

use super::{EurocError, EurocErrorKind};

/// One data row: its 1-based line number and its trimmed fields.
pub(crate) struct Row<'a> {
    pub line: usize,
    pub fields: Vec<&'a str>,
}

impl Row<'_> {
    fn error(&self, path: &Path, problem: String) -> EurocError {
        EurocError::new(
            path,
            EurocErrorKind::Csv {
                line: self.line,
                problem,
            },
        )
    }

    /// Field `i` as integer nanoseconds.
    pub fn t_ns(&self, path: &Path, i: usize) -> Result<i64, EurocError> {
        let field = self.fields.get(i).copied().unwrap_or_default();
        field.parse::<i64>().map_err(|_| {
            self.error(
                path,
                format!("timestamp {field:?} is not an integer number of nanoseconds"),
            )
        })
    }

    /// Field `i` as a finite number.
    pub fn number(&self, path: &Path, i: usize) -> Result<f64, EurocError> {
        let field = self.fields.get(i).copied().unwrap_or_default();
        field
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| {
                self.error(
                    path,
                    format!("field {} ({field:?}) is not a finite number", i + 1),
                )
            })
    }

    /// Fields `from..from + N` as finite numbers.
    pub fn numbers<const N: usize>(
        &self,
        path: &Path,
        from: usize,
    ) -> Result<[f64; N], EurocError> {
        let mut out = [0.0; N];
        for (k, v) in out.iter_mut().enumerate() {
            *v = self.number(path, from + k)?;
        }
        Ok(out)
    }
}

/// Split `text` (the content of `path`) into data rows with a number of fields in `allowed`,
/// checking that the timestamp in field 0 increases strictly. Returns the rows with their
/// timestamps.
pub(crate) fn rows<'a>(
    path: &Path,
    text: &'a str,
    allowed: &[usize],
) -> Result<Vec<(i64, Row<'a>)>, EurocError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut out: Vec<(i64, Row<'a>)> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let row = Row {
            line: i + 1,
            fields,
        };
        if !allowed.contains(&row.fields.len()) {
            let allowed: Vec<String> = allowed.iter().map(ToString::to_string).collect();
            return Err(row.error(
                path,
                format!(
                    "expected {} comma-separated fields, found {}",
                    allowed.join(" or "),
                    row.fields.len()
                ),
            ));
        }
        let t_ns = row.t_ns(path, 0)?;
        if let Some((prev, _)) = out.last()
            && t_ns <= *prev
        {
            return Err(row.error(
                path,
                format!("timestamp {t_ns} does not come after the previous row's {prev}"),
            ));
        }
        out.push((t_ns, row));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn comments_blank_lines_crlf_bom_and_spaces() {
        let text =
            "\u{feff}#timestamp [ns],a,b\r\n\r\n1, 2.5 ,3\r\n# mid comment\r\n  2,4,5  \r\n\n";
        let rows = rows(Path::new("x.csv"), text, &[3]).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].0, 1);
        assert_eq!(rows[0].1.line, 3);
        assert_eq!(
            rows[0].1.numbers::<2>(Path::new("x.csv"), 1).unwrap(),
            [2.5, 3.0]
        );
        assert_eq!(rows[1].1.line, 5);
    }

    #[test]
    fn errors_name_the_line() {
        let path = Path::new("imu0/data.csv");
        let err = rows(path, "#h\n1,2\n2,3,4\n", &[2]).err().unwrap();
        assert!(
            matches!(err.kind, EurocErrorKind::Csv { line: 3, .. }),
            "{err}"
        );
        assert!(
            err.to_string().starts_with("imu0/data.csv: line 3:"),
            "{err}"
        );
        let err = rows(path, "1,2\nx,3\n", &[2]).err().unwrap();
        assert!(
            matches!(err.kind, EurocErrorKind::Csv { line: 2, .. }),
            "{err}"
        );
        let err = rows(path, "5,2\n5,3\n", &[2]).err().unwrap();
        assert!(err.to_string().contains("does not come after"), "{err}");
        let text = "1,nan\n";
        let parsed = rows(path, text, &[2]).unwrap();
        assert!(parsed[0].1.number(path, 1).is_err());
    }
}
