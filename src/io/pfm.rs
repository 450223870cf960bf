//! Disparity files: PFM (Portable Float Map, one channel, little-endian, rows stored bottom to
//! top as the format requires; invalid = `+inf`) and 16-bit PNG (disparity x16, 0 = invalid, the
//! KITTI / OpenCV fixed-point convention). Written atomically.

use std::io::{self, Write};
use std::path::Path;

use image::{ImageBuffer, Luma};

use super::atomic::write_atomic;
use crate::stereo::DisparityMap;

/// Write a disparity map as PFM.
///
/// # Errors
/// I/O errors.
pub fn write_pfm(path: &Path, map: &DisparityMap) -> io::Result<()> {
    write_atomic(path, |w| {
        // A negative scale means little-endian.
        write!(w, "Pf\n{} {}\n-1.0\n", map.width, map.height)?;
        for y in (0..map.height).rev() {
            for v in &map.data[y * map.width..(y + 1) * map.width] {
                w.write_all(&v.to_le_bytes())?;
            }
        }
        Ok(())
    })
}

/// Read a one-channel PFM (either endianness); NaN and infinities become invalid.
///
/// # Errors
/// `InvalidData` for anything that is not a well-formed one-channel PFM.
pub fn read_pfm(path: &Path) -> io::Result<DisparityMap> {
    let bytes = std::fs::read(path)?;
    let bad = |m: &str| io::Error::new(io::ErrorKind::InvalidData, m.to_string());
    // Three whitespace-separated header tokens after the magic, then one whitespace byte.
    let mut tokens = Vec::new();
    let mut pos = 0;
    while tokens.len() < 4 {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        if start == pos {
            return Err(bad("truncated PFM header"));
        }
        tokens.push(String::from_utf8_lossy(&bytes[start..pos]).into_owned());
    }
    pos += 1;
    if tokens[0] != "Pf" {
        return Err(bad("not a one-channel PFM (magic Pf)"));
    }
    let width: usize = tokens[1].parse().map_err(|_| bad("bad PFM width"))?;
    let height: usize = tokens[2].parse().map_err(|_| bad("bad PFM height"))?;
    let scale: f32 = tokens[3].parse().map_err(|_| bad("bad PFM scale"))?;
    let need = width
        .checked_mul(height)
        .and_then(|n| n.checked_mul(4))
        .ok_or_else(|| bad("PFM too large"))?;
    if bytes.len() < pos + need {
        return Err(bad("truncated PFM data"));
    }
    let little = scale < 0.0;
    let mut data = vec![f32::INFINITY; width * height];
    for row in 0..height {
        let y = height - 1 - row;
        for x in 0..width {
            let o = pos + (row * width + x) * 4;
            let b = [bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]];
            let v = if little {
                f32::from_le_bytes(b)
            } else {
                f32::from_be_bytes(b)
            };
            data[y * width + x] = if v.is_finite() { v } else { f32::INFINITY };
        }
    }
    Ok(DisparityMap {
        width,
        height,
        data,
    })
}

/// Write a disparity map as a 16-bit PNG holding `round(16 d)`, 0 where invalid (or negative).
///
/// # Errors
/// I/O and encoding errors.
pub fn write_png16(path: &Path, map: &DisparityMap) -> io::Result<()> {
    let img: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_fn(map.width as u32, map.height as u32, |x, y| {
            let d = map.data[y as usize * map.width + x as usize];
            Luma([if d.is_finite() && d > 0.0 {
                (d * 16.0).round().min(65535.0) as u16
            } else {
                0
            }])
        });
    let mut bytes = Vec::new();
    img.write_to(&mut io::Cursor::new(&mut bytes), image::ImageFormat::Png)
        .map_err(|e| io::Error::other(e.to_string()))?;
    write_atomic(path, |w| w.write_all(&bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pfm_round_trip_keeps_values_and_invalid() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.pfm");
        let map = DisparityMap {
            width: 3,
            height: 2,
            data: vec![1.5, f32::INFINITY, 3.25, 0.0, 7.0, 12.125],
        };
        write_pfm(&path, &map).unwrap();
        assert_eq!(read_pfm(&path).unwrap(), map);
        // Rows are stored bottom to top: the first data value is the last row's first pixel.
        let bytes = std::fs::read(&path).unwrap();
        let header = b"Pf\n3 2\n-1.0\n".len();
        assert_eq!(
            f32::from_le_bytes(bytes[header..header + 4].try_into().unwrap()),
            0.0
        );
    }

    #[test]
    fn png16_holds_sixteenths() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.png");
        let map = DisparityMap {
            width: 2,
            height: 1,
            data: vec![2.5, f32::INFINITY],
        };
        write_png16(&path, &map).unwrap();
        let img = image::open(&path).unwrap().to_luma16();
        assert_eq!(img.get_pixel(0, 0).0[0], 40);
        assert_eq!(img.get_pixel(1, 0).0[0], 0);
    }
}
