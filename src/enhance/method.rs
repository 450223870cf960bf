//! The enhancement methods by name (PRODUCT.md's list), with their parameters in one place:
//! what `reefmap enhance --method`, `process --enhance` and the matching study run.
//!
//! Every method takes an 8-bit gray or colour image and returns one of the same size and kind
//! (alpha dropped). Methods that work on colour alone (the white balances and the channel
//! gains) return a gray image unchanged; histogram equalisation of a gray image is the plain
//! one whichever colour space is named.

use image::DynamicImage;

use super::balance::{Balance, white_balance};
use super::clahe::{ClaheParams, clahe};
use super::dcp::{DcpParams, dehaze};
use super::hazelines::{HazeLinesError, HazeLinesParams, haze_lines};
use super::histeq::{HistEq, hist_eq};
use super::median::{AdaptiveMedianParams, MedianError, MedianParams, median};
use super::sediment::{
    IamfParams, SedimentStream, SedimentVerdict, iamf, improved_adaptive_median,
};

/// An enhancement method, by its command-line name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// The image as it is.
    None,
    /// CLAHE (clip 2, 8x8 tiles; on L of Lab for colour).
    Clahe,
    /// 3x3 median.
    Median,
    /// Adaptive median (windows up to 7x7).
    AdaptiveMedian,
    /// Dark channel prior with guided-filter transmission.
    Dcp,
    /// Underwater dark channel prior (green and blue only).
    Udcp,
    /// Gray-world white balance.
    GrayWorld,
    /// White-patch (max-RGB) white balance.
    WhitePatch,
    /// White patch from each channel's 99th percentile.
    WhitePatchP99,
    /// Histogram equalisation of each RGB channel.
    HistEq,
    /// Histogram equalisation of V of HSV.
    HistEqHsv,
    /// Histogram equalisation of Y of YCbCr.
    HistEqYcbcr,
    /// Hue / channel-gain correction: channel means raised to the strongest.
    HueGain,
    /// Sediment classification, then the improved adaptive median on sediment frames.
    Iamf,
    /// Haze-lines dehazing (Berman et al. 2016; seconds per 640x480 frame: offline only).
    HazeLines,
    /// Underwater haze lines (Berman et al. 2020: per-channel attenuation by water type).
    HazeLinesUw,
}

impl Method {
    /// Every method, in PRODUCT.md's order.
    pub const ALL: [Method; 16] = [
        Method::None,
        Method::Clahe,
        Method::Median,
        Method::AdaptiveMedian,
        Method::Dcp,
        Method::Udcp,
        Method::GrayWorld,
        Method::WhitePatch,
        Method::WhitePatchP99,
        Method::HistEq,
        Method::HistEqHsv,
        Method::HistEqYcbcr,
        Method::HueGain,
        Method::Iamf,
        Method::HazeLines,
        Method::HazeLinesUw,
    ];

    /// Every method fast enough to run on every frame of a dive: all but the haze lines
    /// (seconds a frame); the default of the matching study and of `compare`.
    pub fn per_frame() -> Vec<Method> {
        Self::ALL
            .into_iter()
            .filter(|m| !matches!(m, Method::HazeLines | Method::HazeLinesUw))
            .collect()
    }

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Method::None => "none",
            Method::Clahe => "clahe",
            Method::Median => "median",
            Method::AdaptiveMedian => "adaptive-median",
            Method::Dcp => "dcp",
            Method::Udcp => "udcp",
            Method::GrayWorld => "gray-world",
            Method::WhitePatch => "white-patch",
            Method::WhitePatchP99 => "white-patch-p99",
            Method::HistEq => "hist-eq",
            Method::HistEqHsv => "hist-eq-hsv",
            Method::HistEqYcbcr => "hist-eq-ycbcr",
            Method::HueGain => "hue-gain",
            Method::Iamf => "iamf",
            Method::HazeLines => "haze-lines",
            Method::HazeLinesUw => "haze-lines-uw",
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Every method's parameters (the papers' values by default).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnhanceParams {
    pub clahe: ClaheParams,
    pub median: MedianParams,
    pub adaptive_median: AdaptiveMedianParams,
    pub dcp: DcpParams,
    /// The percentile of `white-patch-p99`.
    pub white_patch_percentile: f64,
    pub haze_lines: HazeLinesParams,
    pub iamf: IamfParams,
}

impl Default for EnhanceParams {
    fn default() -> Self {
        Self {
            clahe: ClaheParams::default(),
            median: MedianParams::default(),
            adaptive_median: AdaptiveMedianParams::default(),
            dcp: DcpParams::default(),
            white_patch_percentile: 99.0,
            haze_lines: HazeLinesParams::default(),
            iamf: IamfParams::default(),
        }
    }
}

/// Errors of an enhancement: parameters a method cannot run with.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EnhanceError {
    #[error(transparent)]
    Median(#[from] MedianError),
    #[error("white-patch percentile {percentile}: in (0, 100]")]
    Percentile { percentile: f64 },
    #[error(transparent)]
    HazeLines(#[from] HazeLinesError),
}

/// `img` enhanced by `method`.
///
/// # Errors
/// Parameters the method cannot run with (a median window other than 3 or 5, a percentile
/// outside (0, 100], haze-lines parameters out of range).
///
/// ```
/// use reefmap::enhance::{EnhanceParams, Method, enhance};
/// let img = image::DynamicImage::ImageLuma8(image::GrayImage::from_pixel(32, 24, image::Luma([90])));
/// let out = enhance(&img, Method::Clahe, &EnhanceParams::default()).unwrap();
/// assert_eq!((out.width(), out.height()), (32, 24));
/// ```
pub fn enhance(
    img: &DynamicImage,
    method: Method,
    params: &EnhanceParams,
) -> Result<DynamicImage, EnhanceError> {
    let img = gray_or_rgb(img);
    let img = img.as_ref();
    Ok(match method {
        Method::None => img.clone(),
        Method::Clahe => clahe(img, &params.clahe),
        Method::Median => median(img, &params.median)?,
        Method::AdaptiveMedian => super::median::adaptive_median(img, &params.adaptive_median)?,
        Method::Dcp => dehaze(img, &params.dcp, false),
        Method::Udcp => dehaze(img, &params.dcp, true),
        Method::GrayWorld => white_balance(img, Balance::GrayWorld),
        Method::WhitePatch => white_balance(img, Balance::WhitePatch),
        Method::WhitePatchP99 => {
            let q = params.white_patch_percentile;
            if !(q > 0.0 && q <= 100.0) {
                return Err(EnhanceError::Percentile { percentile: q });
            }
            white_balance(img, Balance::WhitePatchPercentile(q))
        }
        Method::HistEq => hist_eq(img, HistEq::Rgb),
        Method::HistEqHsv => hist_eq(img, HistEq::Hsv),
        Method::HistEqYcbcr => hist_eq(img, HistEq::Ycbcr),
        Method::HueGain => white_balance(img, Balance::ChannelGain),
        Method::Iamf => iamf(img, &params.iamf),
        Method::HazeLines => haze_lines(img, &params.haze_lines, false)?,
        Method::HazeLinesUw => haze_lines(img, &params.haze_lines, true)?,
    })
}

/// One kind out for each kind in: 8-bit gray or RGB, borrowed where `img` is one already.
fn gray_or_rgb(img: &DynamicImage) -> std::borrow::Cow<'_, DynamicImage> {
    if matches!(
        img,
        DynamicImage::ImageLuma8(_) | DynamicImage::ImageRgb8(_)
    ) {
        std::borrow::Cow::Borrowed(img)
    } else if img.color().has_color() {
        std::borrow::Cow::Owned(DynamicImage::ImageRgb8(img.to_rgb8()))
    } else {
        std::borrow::Cow::Owned(DynamicImage::ImageLuma8(img.to_luma8()))
    }
}

/// A method run over one camera's frames in time order: `iamf` judges gray frames against
/// the camera's earlier ones ([`SedimentStream`]); every other method, and colour frames,
/// are [`enhance`]'s.
///
/// ```
/// use reefmap::enhance::{EnhanceParams, Method, StreamEnhancer};
/// let frame = image::DynamicImage::ImageLuma8(image::GrayImage::from_fn(80, 60, |x, y| {
///     image::Luma([90 + ((x * 7 + y * 3) % 30) as u8])
/// }));
/// let mut camera = StreamEnhancer::new(Method::Iamf, EnhanceParams::default());
/// camera.enhance(&frame, 0).unwrap();
/// // The same view a frame later: clean, so it passes untouched.
/// assert_eq!(camera.enhance(&frame, 33_000_000).unwrap(), frame);
/// assert_eq!(camera.last_verdict().map(|v| v.sediment), Some(false));
/// ```
#[derive(Debug, Clone)]
pub struct StreamEnhancer {
    method: Method,
    params: EnhanceParams,
    sediment: SedimentStream,
    last: Option<SedimentVerdict>,
}

impl StreamEnhancer {
    pub fn new(method: Method, params: EnhanceParams) -> Self {
        Self {
            method,
            sediment: SedimentStream::new(params.iamf.sediment),
            params,
            last: None,
        }
    }

    /// The camera's frame taken at `t_ns`, enhanced. Enhancing a frame again (to time it)
    /// judges it as the first time.
    ///
    /// # Errors
    /// As [`enhance`].
    pub fn enhance(&mut self, img: &DynamicImage, t_ns: i64) -> Result<DynamicImage, EnhanceError> {
        if self.method != Method::Iamf {
            return enhance(img, self.method, &self.params);
        }
        let img = gray_or_rgb(img);
        let img = img.as_ref();
        let verdict = self.sediment.classify(img, t_ns);
        self.last = Some(verdict);
        Ok(if verdict.sediment {
            improved_adaptive_median(img, &self.params.iamf)
        } else {
            img.clone()
        })
    }

    /// The sediment classifier's verdict on the last frame (`iamf` only).
    pub fn last_verdict(&self) -> Option<SedimentVerdict> {
        self.last
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::ValueEnum;

    fn inputs() -> Vec<DynamicImage> {
        let gray = crate::enhance::clahe::tests::test_image(67, 45);
        let rgb = image::RgbImage::from_fn(67, 45, |x, y| {
            let v = gray.get_pixel(x, y).0[0];
            image::Rgb([v / 3, v / 2 + 60, v / 2 + 90])
        });
        let rgba = image::RgbaImage::from_fn(67, 45, |x, y| {
            let p = rgb.get_pixel(x, y).0;
            image::Rgba([p[0], p[1], p[2], 200])
        });
        let gray16 = DynamicImage::ImageLuma8(gray.clone()).to_luma16();
        vec![
            DynamicImage::ImageLuma8(gray),
            DynamicImage::ImageRgb8(rgb),
            DynamicImage::ImageRgba8(rgba),
            DynamicImage::ImageLuma16(gray16),
        ]
    }

    #[test]
    fn every_method_keeps_size_and_gives_8_bit_gray_or_rgb() {
        let params = EnhanceParams::default();
        for img in inputs() {
            for m in Method::ALL {
                let out = enhance(&img, m, &params).unwrap();
                assert_eq!((out.width(), out.height()), (67, 45), "{m}");
                if img.color().has_color() {
                    assert!(
                        matches!(out, DynamicImage::ImageRgb8(_)),
                        "{m}: {:?}",
                        out.color()
                    );
                } else {
                    assert!(
                        matches!(out, DynamicImage::ImageLuma8(_)),
                        "{m}: {:?}",
                        out.color()
                    );
                }
            }
        }
    }

    #[test]
    fn names_are_the_command_line_values() {
        for m in Method::ALL {
            let value = m.to_possible_value().unwrap();
            assert_eq!(value.get_name(), m.name());
            assert_eq!(Method::from_str(m.name(), false), Ok(m));
        }
        assert_eq!(Method::ALL.len(), Method::value_variants().len());
        assert!(Method::from_str("clahe2", false).is_err());
    }

    #[test]
    fn bad_parameters_are_errors() {
        let img = &inputs()[1];
        let mut p = EnhanceParams::default();
        p.median.ksize = 4;
        assert!(matches!(
            enhance(img, Method::Median, &p),
            Err(EnhanceError::Median(_))
        ));
        let p = EnhanceParams {
            white_patch_percentile: 0.0,
            ..EnhanceParams::default()
        };
        assert!(enhance(img, Method::WhitePatchP99, &p).is_err());
    }

    #[test]
    fn a_stream_runs_every_method_but_iamf_as_enhance_does() {
        let p = EnhanceParams::default();
        for img in inputs() {
            for m in Method::per_frame() {
                if m == Method::Iamf && !img.color().has_color() {
                    continue;
                }
                let mut stream = StreamEnhancer::new(m, p);
                for t in 0..2 {
                    assert_eq!(
                        stream.enhance(&img, t * 33_000_000).unwrap(),
                        enhance(&img, m, &p).unwrap(),
                        "{m}"
                    );
                }
            }
        }
    }
}
