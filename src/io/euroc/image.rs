//! Image files of a camera stream: decode one ([`read_image`]) or read only its header
//! ([`probe_image`]). Supported pixel formats, named as ROS `sensor_msgs/Image` encodings:
//! 8-bit gray (`mono8`), 16-bit gray (`mono16`), 8-bit RGB (`rgb8`) and 8-bit RGBA (`rgba8`),
//! in any container the `image` crate reads here (PNG, JPEG, TIFF, PNM).

use std::fmt;
use std::path::Path;

use image::{ColorType, DynamicImage, ImageDecoder, ImageReader};

use super::{EurocError, EurocErrorKind};

/// Pixel format of an image, by its ROS encoding name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PixelEncoding {
    Mono8,
    Mono16,
    Rgb8,
    Rgba8,
}

impl PixelEncoding {
    /// The ROS `sensor_msgs/Image` encoding name (`mono8`, `mono16`, `rgb8`, `rgba8`).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Mono8 => "mono8",
            Self::Mono16 => "mono16",
            Self::Rgb8 => "rgb8",
            Self::Rgba8 => "rgba8",
        }
    }

    /// The encoding of `color`, when reefmap reads it.
    pub fn from_color(color: ColorType) -> Option<Self> {
        match color {
            ColorType::L8 => Some(Self::Mono8),
            ColorType::L16 => Some(Self::Mono16),
            ColorType::Rgb8 => Some(Self::Rgb8),
            ColorType::Rgba8 => Some(Self::Rgba8),
            _ => None,
        }
    }
}

impl fmt::Display for PixelEncoding {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What an image file's header says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageInfo {
    pub width: u32,
    pub height: u32,
    pub encoding: PixelEncoding,
}

fn open(path: &Path) -> Result<ImageReader<std::io::BufReader<std::fs::File>>, EurocError> {
    ImageReader::open(path)
        .and_then(ImageReader::with_guessed_format)
        .map_err(|e| EurocError::io(path, e))
}

fn image_error(path: &Path, source: image::ImageError) -> EurocError {
    match source {
        image::ImageError::IoError(e) => EurocError::io(path, e),
        source => EurocError::new(path, EurocErrorKind::Image { source }),
    }
}

fn unsupported(path: &Path, color: ColorType) -> EurocError {
    EurocError::new(
        path,
        EurocErrorKind::UnsupportedPixels {
            color: format!("{color:?}"),
        },
    )
}

/// Read an image file's size and pixel format from its header, without decoding the pixels.
///
/// # Errors
/// [`EurocErrorKind::NotFound`] / [`EurocErrorKind::Io`] when it cannot be read,
/// [`EurocErrorKind::Image`] when the header is not a known image format,
/// [`EurocErrorKind::UnsupportedPixels`] for a pixel format other than mono8, mono16, rgb8 or
/// rgba8.
pub fn probe_image(path: &Path) -> Result<ImageInfo, EurocError> {
    let decoder = open(path)?
        .into_decoder()
        .map_err(|e| image_error(path, e))?;
    let (width, height) = decoder.dimensions();
    let color = decoder.color_type();
    let encoding = PixelEncoding::from_color(color).ok_or_else(|| unsupported(path, color))?;
    Ok(ImageInfo {
        width,
        height,
        encoding,
    })
}

/// Decode an image file: [`DynamicImage::ImageLuma8`], [`DynamicImage::ImageLuma16`],
/// [`DynamicImage::ImageRgb8`] or [`DynamicImage::ImageRgba8`].
///
/// # Errors
/// As [`probe_image`], and [`EurocErrorKind::Image`] when the pixel data is corrupt.
///
/// # Example
/// ```no_run
/// use reefmap::io::euroc::read_image;
/// let img = read_image("mav0/cam0/data/1403715273262142976.png".as_ref())?;
/// let gray = img.to_luma8();
/// # Ok::<(), reefmap::io::euroc::EurocError>(())
/// ```
pub fn read_image(path: &Path) -> Result<DynamicImage, EurocError> {
    let image = open(path)?.decode().map_err(|e| image_error(path, e))?;
    if PixelEncoding::from_color(image.color()).is_none() {
        return Err(unsupported(path, image.color()));
    }
    Ok(image)
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{GrayImage, ImageBuffer, Luma, Rgb, RgbImage};

    #[test]
    fn gray8_gray16_rgb8_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let g8 = GrayImage::from_fn(5, 3, |x, y| Luma([(x * 10 + y) as u8]));
        let g16: ImageBuffer<Luma<u16>, Vec<u16>> =
            ImageBuffer::from_fn(4, 2, |x, y| Luma([(x * 1000 + y * 7) as u16]));
        let rgb = RgbImage::from_fn(3, 3, |x, y| Rgb([x as u8, y as u8, 200]));
        let (p8, p16, prgb) = (
            dir.path().join("g8.png"),
            dir.path().join("g16.png"),
            dir.path().join("rgb.png"),
        );
        g8.save(&p8).unwrap();
        g16.save(&p16).unwrap();
        rgb.save(&prgb).unwrap();

        let info = probe_image(&p8).unwrap();
        assert_eq!(
            (info.width, info.height, info.encoding),
            (5, 3, PixelEncoding::Mono8)
        );
        assert_eq!(probe_image(&p16).unwrap().encoding, PixelEncoding::Mono16);
        assert_eq!(probe_image(&prgb).unwrap().encoding.as_str(), "rgb8");

        assert_eq!(read_image(&p8).unwrap().as_luma8(), Some(&g8));
        assert_eq!(read_image(&p16).unwrap().as_luma16(), Some(&g16));
        assert_eq!(read_image(&prgb).unwrap().as_rgb8(), Some(&rgb));
    }

    #[test]
    fn missing_corrupt_and_unsupported() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("none.png");
        assert!(matches!(
            read_image(&missing).unwrap_err().kind,
            EurocErrorKind::NotFound
        ));
        let junk = dir.path().join("junk.png");
        std::fs::write(&junk, b"not an image at all").unwrap();
        let err = probe_image(&junk).unwrap_err();
        assert!(matches!(err.kind, EurocErrorKind::Image { .. }), "{err}");
        let la = dir.path().join("la.png");
        image::GrayAlphaImage::new(2, 2).save(&la).unwrap();
        let err = probe_image(&la).unwrap_err();
        assert!(
            matches!(err.kind, EurocErrorKind::UnsupportedPixels { .. }),
            "{err}"
        );
        assert!(read_image(&la).is_err());
    }
}
