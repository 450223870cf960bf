//! Underwater image enhancement and the image metrics that score it (issue 14).
//!
//! The monocular path of the underwater-SLAM literature enhances every frame before tracking;
//! researchers compare the methods by full-reference metrics against reference images and by
//! what they do to feature matching. This module holds one file per method family, each with
//! its own parameters struct (`Default` = the papers' values), 8-bit in and out:
//!
//! - [`balance`]: gray-world, white-patch, percentile white-patch balance and the hue /
//!   channel-gain correction;
//! - [`clahe`](mod@clahe): contrast-limited adaptive histogram equalisation as OpenCV's
//!   `createCLAHE(clipLimit, tileGridSize)->apply` computes it, on L of Lab for colour;
//! - [`dcp`]: dark channel prior dehazing with guided filtering, and its underwater variant;
//! - [`hazelines`]: haze-lines (non-local) dehazing, a weighted-least-squares transmission,
//!   and its underwater variant choosing among Jerlov water types;
//! - [`histeq`]: histogram equalisation per RGB channel, on V of HSV and on Y of YCbCr;
//! - [`lab`]: sRGB to CIE Lab and back (OpenCV's 8-bit encoding);
//! - [`median`](mod@median): the square median (`medianBlur`) and the adaptive median filter;
//! - [`sediment`]: the near-bottom sediment pipeline (`iamf`): HSV sediment classification with
//!   row weights, then the improved adaptive median (Pauta-criterion window growth) on the
//!   frames that hold sediment only;
//! - [`method`]: the methods by their command-line names, [`enhance`] runs one;
//! - [`metrics`]: PSNR and SSIM as scikit-image computes them; [`quality`]: the no-reference
//!   mean gradient, UCIQE and UIQM.

pub mod balance;
pub mod clahe;
pub mod dcp;
pub mod hazelines;
pub mod histeq;
pub mod lab;
pub mod median;
pub mod method;
pub mod metrics;
pub mod quality;
pub mod sediment;

pub use balance::{Balance, white_balance};
pub use clahe::{ClaheParams, clahe, clahe_gray};
pub use dcp::{DcpParams, dehaze};
pub use hazelines::{HazeLinesError, HazeLinesParams, haze_lines};
pub use histeq::{HistEq, hist_eq};
pub use median::{AdaptiveMedianParams, MedianError, MedianParams, adaptive_median, median};
pub use method::{EnhanceError, EnhanceParams, Method, StreamEnhancer, enhance};
pub use metrics::{MetricsError, psnr, ssim};
pub use quality::{Uiqm, mean_gradient, uciqe, uiqm};
pub use sediment::{
    GrayRule, IamfParams, SedimentParams, SedimentStream, SedimentVerdict, classify, iamf,
    improved_adaptive_median,
};

/// `x` in `[0, 255]` rounded to the nearest level, ties to even (`cvRound`, as OpenCV's
/// look-up tables round), clamped: adding and taking away 1.5 * 2^23 leaves an `f32` in
/// `[0, 2^22)` rounded to an integer in the default rounding mode, inline
/// (`f32::round_ties_even` is a library call on baseline x86-64).
#[inline]
pub(crate) fn round_to_level(x: f32) -> u8 {
    const MAGIC: f32 = 12_582_912.0;
    ((x.clamp(0.0, 255.0) + MAGIC) - MAGIC) as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounding_is_to_even() {
        for k in 0..=510 {
            let x = k as f32 * 0.5;
            assert_eq!(round_to_level(x), x.round_ties_even() as u8, "{x}");
        }
        assert_eq!(round_to_level(254.7), 255);
        assert_eq!(round_to_level(300.0), 255);
        assert_eq!(round_to_level(-3.0), 0);
        assert_eq!(round_to_level(2.4999), 2);
    }
}
