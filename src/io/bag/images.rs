//! Walking a bag's files in order, and decoding its images when their frame is loaded.

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use image::{DynamicImage, GrayImage, ImageBuffer, Luma, RgbImage, RgbaImage};

use super::{bag_error, msgs};
use crate::io::euroc::{EurocError, PixelEncoding};

type Reader = mcap::io::MessageReader<BufReader<File>>;

fn open(path: &Path) -> Result<Reader, EurocError> {
    let file = File::open(path).map_err(|e| EurocError::io(path, e))?;
    Ok(mcap::io::MessageReader::new(BufReader::with_capacity(
        1 << 20,
        file,
    )))
}

fn mcap_problem(e: &mcap::McapError) -> String {
    format!("not a readable MCAP file: {e}")
}

/// Call `visit(ordinal, message)` for every message of `path` in file order (`ordinal` counts
/// from 0).
///
/// # Errors
/// The file cannot be opened, or its records are not MCAP (named with the message count
/// read before the problem).
pub(super) fn scan(
    path: &Path,
    visit: &mut dyn FnMut(u64, &mcap::Message<'static>),
) -> Result<(), EurocError> {
    for (ordinal, message) in (0_u64..).zip(open(path)?) {
        let message = message.map_err(|e| {
            let at = if ordinal == 0 {
                String::new()
            } else {
                format!(" (after {ordinal} messages)")
            };
            bag_error(path, format!("{}{at}", mcap_problem(&e)))
        })?;
        visit(ordinal, &message);
    }
    Ok(())
}

/// A position in one of the bag's files and the reader that stands there.
struct Cursor {
    file: usize,
    /// The ordinal the reader yields next.
    next: u64,
    reader: Reader,
}

/// The bag's files, and one reader moving forward through them (see the module docs).
pub struct BagImages {
    files: Vec<PathBuf>,
    cursor: Mutex<Option<Cursor>>,
}

impl std::fmt::Debug for BagImages {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BagImages")
            .field("files", &self.files)
            .finish()
    }
}

impl BagImages {
    pub fn new(files: Vec<PathBuf>) -> Self {
        Self {
            files,
            cursor: Mutex::new(None),
        }
    }

    /// The `ordinal`-th message of file `file`.
    fn message(&self, file: usize, ordinal: u64) -> Result<mcap::Message<'static>, EurocError> {
        let path = self
            .files
            .get(file)
            .ok_or_else(|| bag_error(&self.files[0], format!("no file {file} in the bag")))?;
        let mut guard = self
            .cursor
            .lock()
            .map_err(|_| bag_error(path, "the bag's reader was poisoned by a panic"))?;
        let reusable = guard
            .as_ref()
            .is_some_and(|c| c.file == file && c.next <= ordinal);
        if !reusable {
            *guard = Some(Cursor {
                file,
                next: 0,
                reader: open(path)?,
            });
        }
        let cursor = guard
            .as_mut()
            .ok_or_else(|| bag_error(path, "the bag's reader is gone"))?;
        loop {
            let message = cursor
                .reader
                .next()
                .ok_or_else(|| {
                    bag_error(
                        path,
                        format!("message {ordinal} is past the end of the file"),
                    )
                })?
                .map_err(|e| bag_error(path, mcap_problem(&e)))?;
            cursor.next += 1;
            if cursor.next > ordinal {
                return Ok(message);
            }
        }
    }
}

/// One image in a bag: which file, which message.
#[derive(Debug, Clone)]
pub struct BagImage {
    pub store: Arc<BagImages>,
    pub file: usize,
    pub ordinal: u64,
    pub topic: String,
}

impl PartialEq for BagImage {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.store, &other.store)
            && self.file == other.file
            && self.ordinal == other.ordinal
    }
}

impl Eq for BagImage {}

impl BagImage {
    /// The file that holds it.
    pub fn path(&self) -> &Path {
        &self.store.files[self.file]
    }

    /// Read and decode it.
    ///
    /// # Errors
    /// The message cannot be read, is not an image, or holds pixels reefmap does not read
    /// (the module docs list the encodings), named with its topic and stamp.
    pub fn read(&self) -> Result<DynamicImage, EurocError> {
        let message = self.store.message(self.file, self.ordinal)?;
        let type_name = message
            .channel
            .schema
            .as_ref()
            .map(|s| msgs::canonical_type(&s.name))
            .unwrap_or_default();
        let at = |problem: String| {
            bag_error(
                self.path(),
                format!("{} message {}: {problem}", self.topic, self.ordinal),
            )
        };
        match type_name.as_str() {
            msgs::IMAGE => {
                let m: msgs::Image = msgs::decode(&message.data).map_err(at)?;
                image_from_raw(&m).map_err(at)
            }
            msgs::COMPRESSED_IMAGE => {
                let m: msgs::CompressedImage = msgs::decode(&message.data).map_err(at)?;
                let img = image::load_from_memory(&m.data)
                    .map_err(|e| at(format!("cannot decode {:?} image: {e}", m.format)))?;
                if PixelEncoding::from_color(img.color()).is_none() {
                    return Err(at(format!(
                        "unsupported pixel format {:?} in {:?} image",
                        img.color(),
                        m.format
                    )));
                }
                Ok(img)
            }
            other => Err(at(format!("a {other} message, not an image"))),
        }
    }
}

/// Pixels of a `sensor_msgs/msg/Image`: mono8 / 8UC1, mono16 / 16UC1 (either byte order),
/// rgb8, bgr8, rgba8, bgra8; rows `step` bytes apart (padding ignored).
pub fn image_from_raw(m: &msgs::Image) -> Result<DynamicImage, String> {
    let (w, h) = (m.width as usize, m.height as usize);
    let bytes_per_pixel = match m.encoding.as_str() {
        "mono8" | "8UC1" => 1,
        "mono16" | "16UC1" => 2,
        "rgb8" | "bgr8" | "8UC3" => 3,
        "rgba8" | "bgra8" | "8UC4" => 4,
        other => {
            return Err(format!(
                "unsupported image encoding {other:?} (supported: mono8, mono16, rgb8, bgr8, rgba8, bgra8)"
            ));
        }
    };
    let row = w * bytes_per_pixel;
    let step = m.step as usize;
    if w == 0 || h == 0 {
        return Err(format!("empty image ({w}x{h})"));
    }
    if step < row {
        return Err(format!("step {step} is shorter than a row of {row} bytes"));
    }
    let needed = step * (h - 1) + row;
    if m.data.len() < needed {
        return Err(format!(
            "{} bytes of data for a {w}x{h} {} image with step {step} (needs {needed})",
            m.data.len(),
            m.encoding
        ));
    }
    let mut packed = Vec::with_capacity(row * h);
    for y in 0..h {
        packed.extend_from_slice(&m.data[y * step..y * step + row]);
    }
    let (wu, hu) = (m.width, m.height);
    let bad = || "image buffer does not match its size".to_string();
    Ok(match m.encoding.as_str() {
        "mono8" | "8UC1" => {
            DynamicImage::ImageLuma8(GrayImage::from_raw(wu, hu, packed).ok_or_else(bad)?)
        }
        "mono16" | "16UC1" => {
            let big = m.is_bigendian != 0;
            let px: Vec<u16> = packed
                .chunks_exact(2)
                .map(|c| {
                    if big {
                        u16::from_be_bytes([c[0], c[1]])
                    } else {
                        u16::from_le_bytes([c[0], c[1]])
                    }
                })
                .collect();
            DynamicImage::ImageLuma16(
                ImageBuffer::<Luma<u16>, Vec<u16>>::from_raw(wu, hu, px).ok_or_else(bad)?,
            )
        }
        "rgb8" | "8UC3" => {
            DynamicImage::ImageRgb8(RgbImage::from_raw(wu, hu, packed).ok_or_else(bad)?)
        }
        "bgr8" => {
            for px in packed.chunks_exact_mut(3) {
                px.swap(0, 2);
            }
            DynamicImage::ImageRgb8(RgbImage::from_raw(wu, hu, packed).ok_or_else(bad)?)
        }
        "rgba8" | "8UC4" => {
            DynamicImage::ImageRgba8(RgbaImage::from_raw(wu, hu, packed).ok_or_else(bad)?)
        }
        _ => {
            for px in packed.chunks_exact_mut(4) {
                px.swap(0, 2);
            }
            DynamicImage::ImageRgba8(RgbaImage::from_raw(wu, hu, packed).ok_or_else(bad)?)
        }
    })
}

/// A `sensor_msgs/msg/Image` of `image` (mono8, mono16 little-endian, rgb8 or rgba8; no
/// padding).
pub fn raw_from_image(image: &DynamicImage, header: msgs::Header) -> Result<msgs::Image, String> {
    let (width, height) = (image.width(), image.height());
    let (encoding, bpp, data) = match image {
        DynamicImage::ImageLuma8(g) => ("mono8", 1, g.as_raw().clone()),
        DynamicImage::ImageLuma16(g) => (
            "mono16",
            2,
            g.as_raw().iter().flat_map(|v| v.to_le_bytes()).collect(),
        ),
        DynamicImage::ImageRgb8(c) => ("rgb8", 3, c.as_raw().clone()),
        DynamicImage::ImageRgba8(c) => ("rgba8", 4, c.as_raw().clone()),
        other => {
            return Err(format!(
                "cannot write {:?} pixels as a ROS image",
                other.color()
            ));
        }
    };
    Ok(msgs::Image {
        header,
        height,
        width,
        encoding: encoding.into(),
        is_bigendian: 0,
        step: width * bpp,
        data: serde_bytes::ByteBuf::from(data),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_bytes::ByteBuf;

    fn msg(encoding: &str, w: u32, h: u32, step: u32, data: Vec<u8>, big: bool) -> msgs::Image {
        msgs::Image {
            header: msgs::Header::default(),
            height: h,
            width: w,
            encoding: encoding.into(),
            is_bigendian: u8::from(big),
            step,
            data: ByteBuf::from(data),
        }
    }

    #[test]
    fn padded_rows_and_every_encoding() {
        // 2x2 mono8 with one byte of padding a row.
        let img = image_from_raw(&msg("mono8", 2, 2, 3, vec![1, 2, 99, 3, 4, 99], false)).unwrap();
        assert_eq!(img.to_luma8().as_raw(), &vec![1, 2, 3, 4]);
        let be = image_from_raw(&msg("mono16", 1, 1, 2, vec![1, 2], true)).unwrap();
        let le = image_from_raw(&msg("mono16", 1, 1, 2, vec![1, 2], false)).unwrap();
        assert_eq!(be.as_luma16().unwrap().as_raw(), &vec![0x0102]);
        assert_eq!(le.as_luma16().unwrap().as_raw(), &vec![0x0201]);
        let bgr = image_from_raw(&msg("bgr8", 1, 1, 4, vec![10, 20, 30, 0], false)).unwrap();
        assert_eq!(bgr.as_rgb8().unwrap().as_raw(), &vec![30, 20, 10]);
        let rgb = image_from_raw(&msg("rgb8", 1, 1, 3, vec![10, 20, 30], false)).unwrap();
        assert_eq!(rgb.as_rgb8().unwrap().as_raw(), &vec![10, 20, 30]);
        let bgra = image_from_raw(&msg("bgra8", 1, 1, 4, vec![1, 2, 3, 4], false)).unwrap();
        assert_eq!(bgra.as_rgba8().unwrap().as_raw(), &vec![3, 2, 1, 4]);
    }

    #[test]
    fn short_data_bad_step_and_unknown_encodings_are_named() {
        let e = image_from_raw(&msg("mono8", 4, 2, 4, vec![0; 7], false)).unwrap_err();
        assert!(e.contains("needs 8"), "{e}");
        let e = image_from_raw(&msg("mono8", 4, 2, 3, vec![0; 8], false)).unwrap_err();
        assert!(e.contains("step 3"), "{e}");
        let e = image_from_raw(&msg("bayer_rggb8", 2, 2, 2, vec![0; 4], false)).unwrap_err();
        assert!(e.contains("bayer_rggb8"), "{e}");
    }

    #[test]
    fn images_round_trip_through_messages() {
        let g =
            DynamicImage::ImageLuma8(GrayImage::from_fn(5, 3, |x, y| Luma([(x * 9 + y) as u8])));
        let m = raw_from_image(&g, msgs::Header::default()).unwrap();
        assert_eq!(image_from_raw(&m).unwrap(), g);
        let c = DynamicImage::ImageRgb8(RgbImage::from_fn(4, 2, |x, y| {
            image::Rgb([x as u8, y as u8, 7])
        }));
        let m = raw_from_image(&c, msgs::Header::default()).unwrap();
        assert_eq!(image_from_raw(&m).unwrap(), c);
        let g16 = DynamicImage::ImageLuma16(ImageBuffer::from_fn(3, 2, |x, y| {
            Luma([(x * 1000 + y) as u16])
        }));
        let m = raw_from_image(&g16, msgs::Header::default()).unwrap();
        assert_eq!(image_from_raw(&m).unwrap(), g16);
    }
}
