//! Underwater image enhancement and the image metrics that score it (issue 14, in progress).
//!
//! The monocular path of the underwater-SLAM literature enhances every frame before tracking;
//! researchers compare the methods by full-reference metrics against reference images and by
//! what they do to feature matching. This module holds one file per method family, each with
//! its own parameters struct (`Default` = the papers' values), 8-bit in and out:
//!
//! - [`balance`]: gray-world, white-patch and percentile white-patch balance;
//! - [`clahe`]: contrast-limited adaptive histogram equalisation as OpenCV's
//!   `createCLAHE(clipLimit, tileGridSize)->apply` computes it (gray images so far);
//! - [`dcp`]: dark channel prior dehazing with guided filtering, and its underwater variant;
//! - [`histeq`]: histogram equalisation per RGB channel, on V of HSV and on Y of YCbCr;
//! - [`median`]: the square median (`medianBlur`) and the adaptive median filter;
//! - [`metrics`]: PSNR and SSIM as scikit-image computes them.
//!
//! Still to come (issue 14): CLAHE on L of Lab for colour, hue-gain correction, the sediment classifier and
//! the improved adaptive median, mean gradient, UCIQE, UIQM, `reefmap enhance`, `process
//! --enhance` and the feature-matching study.

pub mod balance;
pub mod clahe;
pub mod dcp;
pub mod histeq;
pub mod median;
pub mod metrics;

pub use balance::{Balance, white_balance};
pub use clahe::{ClaheParams, clahe_gray};
pub use dcp::{DcpParams, dehaze};
pub use histeq::{HistEq, hist_eq};
pub use median::{AdaptiveMedianParams, MedianError, MedianParams, adaptive_median, median};
pub use metrics::{MetricsError, psnr, ssim};
