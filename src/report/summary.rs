//! The summary table and the stage timings, read from `summary.json`'s content.
//!
//! Scalars are shown as they are (strings, booleans, `null`), numbers with 4 significant
//! digits ([`format_number`]); nested objects are flattened to `outer.inner` keys; arrays of up
//! to 3 scalars are shown inline (`[0.01, 0.002, -0.003]`), longer ones by their length.
//! `stage_ms` is left out of the table: the timings chart shows it. A few headline figures come
//! first ([`HEADLINE_KEYS`]), the rest in the order of the JSON object (alphabetical, as
//! serde_json's map keeps them).

use serde_json::Value;

use super::html;

/// Keys shown first, in this order, when the summary has them.
const HEADLINE_KEYS: [&str; 12] = [
    "mode",
    "frames",
    "duration_s",
    "wall_s",
    "fps",
    "keyframes",
    "tracking_lost_frames",
    "ate_rmse_m",
    "ate_percent_of_path",
    "path_length_m",
    "align",
    "scale",
];

/// The key of the timings, which the table leaves to the timings chart.
const STAGE_KEY: &str = "stage_ms";

/// The most rows in one column of the table; more rows go into further columns.
const ROWS_PER_COLUMN: usize = 14;

/// `value` with 4 significant digits, trailing zeros dropped: fixed notation from 1e-4 to 1e9,
/// exponent notation outside (`1.25e-7`); integral values in fixed notation show all their
/// digits (`235749`).
pub(crate) fn format_number(value: f64) -> String {
    if !value.is_finite() {
        return format!("{value}");
    }
    if value == 0.0 {
        return "0".into();
    }
    let magnitude = value.abs();
    if (1e-4..1e9).contains(&magnitude) {
        let decimals = (3 - magnitude.log10().floor() as i32).max(0) as usize;
        trim_zeros(format!("{value:.decimals$}"))
    } else {
        let text = format!("{value:.3e}");
        match text.split_once('e') {
            Some((mantissa, exponent)) => format!("{}e{exponent}", trim_zeros(mantissa.into())),
            None => text,
        }
    }
}

/// `text` without trailing zeros after a decimal point (and without the point left bare).
fn trim_zeros(text: String) -> String {
    if !text.contains('.') {
        return text;
    }
    text.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// One JSON value as table text; `None` for objects (which are flattened instead).
fn format_value(value: &Value) -> Option<String> {
    match value {
        Value::Null => Some("null".into()),
        Value::Bool(b) => Some(b.to_string()),
        Value::String(s) => Some(s.clone()),
        Value::Number(n) => Some(format_json_number(n)),
        Value::Array(items) => Some(format_array(items)),
        Value::Object(_) => None,
    }
}

/// A JSON number: integers with all their digits, floats by [`format_number`].
fn format_json_number(n: &serde_json::Number) -> String {
    if let Some(i) = n.as_i64() {
        return i.to_string();
    }
    if let Some(u) = n.as_u64() {
        return u.to_string();
    }
    n.as_f64().map_or_else(|| n.to_string(), format_number)
}

/// Up to 3 scalars inline, in brackets; otherwise the number of items.
fn format_array(items: &[Value]) -> String {
    let scalars: Option<Vec<String>> = items
        .iter()
        .map(|v| match v {
            Value::Array(_) | Value::Object(_) => None,
            scalar => format_value(scalar),
        })
        .collect();
    match scalars {
        Some(texts) if texts.len() <= 3 => format!("[{}]", texts.join(", ")),
        _ => format!("({} items)", items.len()),
    }
}

/// Push the rows of `value` under `key`: one for a scalar or an array, the flattened fields
/// of an object.
fn flatten_into(key: String, value: &Value, rows: &mut Vec<(String, String)>) {
    match value {
        Value::Object(map) => {
            for (inner, v) in map {
                flatten_into(format!("{key}.{inner}"), v, rows);
            }
        }
        other => {
            if let Some(text) = format_value(other) {
                rows.push((key, text));
            }
        }
    }
}

/// The table's rows `(key, text)`: headline keys first, then the rest, `stage_ms` left out.
/// A summary that is not an object gives one row, `summary`.
pub(crate) fn rows(summary: &Value) -> Vec<(String, String)> {
    let Value::Object(map) = summary else {
        let mut rows = Vec::new();
        flatten_into("summary".into(), summary, &mut rows);
        return rows;
    };
    let mut rows = Vec::new();
    for key in HEADLINE_KEYS {
        if let Some(v) = map.get(key) {
            flatten_into(key.to_string(), v, &mut rows);
        }
    }
    for (key, v) in map {
        if key != STAGE_KEY && !HEADLINE_KEYS.contains(&key.as_str()) {
            flatten_into(key.clone(), v, &mut rows);
        }
    }
    rows
}

/// The summary as HTML: the rows in columns of at most [`ROWS_PER_COLUMN`], side by side.
pub(crate) fn table(summary: &Value) -> String {
    let rows = rows(summary);
    if rows.is_empty() {
        return html::note("The summary has no figures.");
    }
    let columns = rows.len().div_ceil(ROWS_PER_COLUMN);
    let per_column = rows.len().div_ceil(columns);
    let tables: Vec<String> = rows.chunks(per_column).map(column_table).collect();
    html::row(&tables)
}

/// One column of the summary table.
fn column_table(rows: &[(String, String)]) -> String {
    let mut out = String::from("<table class=\"figures\">\n");
    for (key, text) in rows {
        out.push_str(&format!(
            "<tr><td class=\"key\">{}</td><td class=\"value\">{}</td></tr>\n",
            html::escape(key),
            html::escape(text)
        ));
    }
    out.push_str("</table>");
    out
}

/// `stage_ms`'s stages with a positive, finite time, largest first (ties in the JSON's
/// order); empty when there is no `stage_ms` object.
pub(crate) fn stage_timings(summary: &Value) -> Vec<(String, f64)> {
    let Some(Value::Object(stages)) = summary.get(STAGE_KEY) else {
        return Vec::new();
    };
    let mut out: Vec<(String, f64)> = stages
        .iter()
        .filter_map(|(name, v)| v.as_f64().map(|ms| (name.clone(), ms)))
        .filter(|(_, ms)| ms.is_finite() && *ms > 0.0)
        .collect();
    out.sort_by(|a, b| b.1.total_cmp(&a.1));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn numbers_have_four_significant_digits() {
        assert_eq!(format_number(0.0), "0");
        assert_eq!(format_number(19.966666667), "19.97");
        assert_eq!(format_number(0.0009982062), "0.0009982");
        assert_eq!(format_number(1522.90075), "1523");
        assert_eq!(format_number(235749.0), "235749");
        assert_eq!(format_number(2.1797), "2.18");
        assert_eq!(format_number(1.0), "1");
        assert_eq!(format_number(-0.0030446), "-0.003045");
        assert_eq!(format_number(0.99996), "1");
        assert_eq!(format_number(1.25e-7), "1.25e-7");
        assert_eq!(format_number(3.0e12), "3e12");
        assert_eq!(format_number(f64::NAN), "NaN");
    }

    #[test]
    fn rows_flatten_objects_and_skip_stage_ms() {
        let summary = json!({
            "zeta": true,
            "mode": "stereo",
            "nested": { "a": 1, "b": { "c": "x" } },
            "bias": [0.00015955, 0.009151, -0.0030446],
            "long": [1, 2, 3, 4],
            "none": null,
            "stage_ms": { "rectify": 10.0 },
        });
        let rows = rows(&summary);
        let keys: Vec<&str> = rows.iter().map(|(k, _)| k.as_str()).collect();
        assert_eq!(
            keys,
            [
                "mode",
                "bias",
                "long",
                "nested.a",
                "nested.b.c",
                "none",
                "zeta"
            ]
        );
        assert_eq!(rows[1].1, "[0.0001596, 0.009151, -0.003045]");
        assert_eq!(rows[2].1, "(4 items)");
        assert_eq!(rows[5].1, "null");
        assert_eq!(rows[6].1, "true");
    }

    #[test]
    fn stage_timings_drop_zeros_and_sort() {
        let summary = json!({ "stage_ms": { "a": 1.0, "b": 0.0, "c": 5.0, "d": "x" } });
        let stages = stage_timings(&summary);
        assert_eq!(stages, vec![("c".to_string(), 5.0), ("a".to_string(), 1.0)]);
        assert!(stage_timings(&json!({})).is_empty());
        assert!(stage_timings(&json!([1, 2])).is_empty());
    }

    #[test]
    fn table_escapes_and_splits_into_columns() {
        let mut map = serde_json::Map::new();
        for i in 0..30 {
            map.insert(format!("k{i:02}"), json!(i));
        }
        map.insert("tag".into(), json!("<b>"));
        let html = table(&Value::Object(map));
        assert_eq!(html.matches("<table").count(), 3);
        assert!(html.contains("&lt;b&gt;"));
    }
}
