//! `reefmap enhance INPUT --method M --out DIR [--reference DIR] [--repeat N] [--json]`:
//! enhance an image, a folder of images or every camera of a recording (EuRoC folder), write
//! the results as PNG, and score them: always the no-reference figures (mean gradient, UCIQE,
//! UIQM), and with `--reference` PSNR and SSIM against the reference of the same name.
//!
//! Outputs: an image `NAME.ext` becomes `DIR/NAME.png`; a recording's camera `camN` image
//! `data/T.png` becomes `DIR/camN/T.png`. Each file is written atomically. `ms_per_image` is
//! the time of the method alone (no decoding, encoding or scoring): the images are enhanced
//! `--repeat` times each, and it is the median over those passes of a pass's mean per image.
//!
//! `reefmap enhance DIVE --study [--methods LIST] [--json]` runs the feature-matching study
//! ([`crate::eval::matching`]) on camera 0 of a recording once per method: ORB matches between
//! frames k and k+20, k+30, their success rate, mean count and, with a simulated dive's truth,
//! the matching error rate. The methods default to all but the haze lines (seconds a frame).

use std::path::{Path, PathBuf};
use std::time::Instant;

use image::ImageEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use serde::Serialize;

use super::{bad_argument, bad_input};
use crate::enhance::{
    EnhanceParams, Method, StreamEnhancer, enhance, mean_gradient, psnr, ssim, uciqe, uiqm,
};
use crate::io::bag::BagTopics;
use crate::io::euroc::{ImageSource, read_image};
use crate::rig::Medium;

/// File extensions read as images in a folder.
const IMAGE_EXTENSIONS: [&str; 9] = [
    "png", "jpg", "jpeg", "bmp", "tif", "tiff", "pgm", "ppm", "webp",
];

/// Enhance images and score them.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// An image, a folder of images, or a recording (EuRoC/ASL folder: every camera).
    pub input: PathBuf,
    /// The enhancement method.
    #[arg(long, value_enum, required_unless_present = "study")]
    pub method: Option<Method>,
    /// Output folder (created).
    #[arg(long, required_unless_present = "study")]
    pub out: Option<PathBuf>,
    /// Folder of reference images, matched by name (file stem): adds PSNR and SSIM.
    #[arg(long)]
    pub reference: Option<PathBuf>,
    /// Enhance every image this many times; `ms_per_image` is the median pass.
    #[arg(long, default_value_t = 1)]
    pub repeat: usize,
    /// Run the feature-matching study on a recording (camera 0) instead: one row per method.
    #[arg(long, conflicts_with_all = ["method", "out", "reference"])]
    pub study: bool,
    /// The study's methods (comma-separated; default: all but haze-lines and haze-lines-uw).
    #[arg(long, value_enum, value_delimiter = ',', requires = "study")]
    pub methods: Vec<Method>,
    /// Print one JSON object (PRODUCT.md's keys, and each image's figures).
    #[arg(long)]
    pub json: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

#[derive(Debug, Serialize)]
struct StudyRow {
    method: Method,
    #[serde(flatten)]
    result: crate::eval::matching::StudyResult,
}

/// One input image and where its output goes.
struct Job {
    /// A recording's camera, the image's index in it and its time stamp: the camera's
    /// images are one stream, enhanced in time order.
    camera: Option<(String, usize, i64)>,
    input: ImageSource,
    /// The name the reference is looked up by (the file stem).
    stem: String,
    output: PathBuf,
}

/// The metrics of one image, or their means over the images.
#[derive(Debug, Serialize)]
struct Scores {
    #[serde(skip_serializing_if = "Option::is_none")]
    psnr: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    ssim: Option<f64>,
    mean_gradient: f64,
    uciqe: f64,
    uiqm: f64,
}

impl Scores {
    /// The means of `scores` (PSNR and SSIM where a reference scored them).
    fn mean(scores: &[ImageScore], scored: bool) -> Self {
        let of = |f: fn(&Scores) -> f64| mean(scores.iter().map(|s| f(&s.scores)));
        Self {
            psnr: scored.then(|| mean(scores.iter().filter_map(|s| s.scores.psnr))),
            ssim: scored.then(|| mean(scores.iter().filter_map(|s| s.scores.ssim))),
            mean_gradient: of(|s| s.mean_gradient),
            uciqe: of(|s| s.uciqe),
            uiqm: of(|s| s.uiqm),
        }
    }
}

#[derive(Debug, Serialize)]
struct ImageScore {
    name: String,
    ms: f64,
    #[serde(flatten)]
    scores: Scores,
    /// `iamf`: whether the classifier judged the image to hold sediment.
    #[serde(skip_serializing_if = "Option::is_none")]
    sediment: Option<bool>,
    /// `iamf`: the classifier's weighted fraction, where it measured one.
    #[serde(skip_serializing_if = "Option::is_none")]
    sediment_fraction: Option<f64>,
}

#[derive(Debug, Serialize)]
struct Report {
    method: Method,
    images: usize,
    ms_per_image: f64,
    repeat: usize,
    #[serde(flatten)]
    scores: Scores,
    /// With `iamf` on a simulated dive whose `sim.json` lists `sediment_frames`: the
    /// classifier's verdicts against them.
    #[serde(skip_serializing_if = "Option::is_none")]
    sediment: Option<SedimentScore>,
    per_image: Vec<ImageScore>,
}

/// The sediment classifier against a simulated dive's truth (every camera's frames).
#[derive(Debug, Default, Serialize)]
struct SedimentScore {
    frames: usize,
    true_positive: usize,
    false_positive: usize,
    true_negative: usize,
    false_negative: usize,
    accuracy: f64,
    /// `None` when no frame was judged to hold sediment.
    precision: Option<f64>,
    /// `None` when no frame holds sediment.
    recall: Option<f64>,
}

impl SedimentScore {
    fn add(&mut self, predicted: bool, truth: bool) {
        self.frames += 1;
        match (predicted, truth) {
            (true, true) => self.true_positive += 1,
            (true, false) => self.false_positive += 1,
            (false, false) => self.true_negative += 1,
            (false, true) => self.false_negative += 1,
        }
    }

    fn finish(mut self) -> Self {
        let ratio = |a: usize, b: usize| (b > 0).then(|| a as f64 / b as f64);
        self.accuracy = ratio(self.true_positive + self.true_negative, self.frames).unwrap_or(0.0);
        self.precision = ratio(self.true_positive, self.true_positive + self.false_positive);
        self.recall = ratio(self.true_positive, self.true_positive + self.false_negative);
        self
    }
}

/// A simulated dive's `sediment_frames` (camera name to frame indices), when `input` is one.
fn sediment_truth(
    input: &Path,
) -> anyhow::Result<Option<std::collections::HashMap<String, Vec<usize>>>> {
    let json = input.join("sim.json");
    if !json.is_file() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&json).map_err(|e| bad_input(&json, e))?;
    let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad_input(&json, e))?;
    let Some(frames) = value.get("sediment_frames") else {
        return Ok(None);
    };
    let frames = serde_json::from_value(frames.clone()).map_err(|e| bad_input(&json, e))?;
    Ok(Some(frames))
}

fn is_image(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

fn stem(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// The images of a folder, by name.
fn folder_images(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| bad_input(dir, e))? {
        let path = entry.map_err(|e| bad_input(dir, e))?.path();
        if path.is_file() && is_image(&path) {
            files.push(path);
        }
    }
    files.sort();
    Ok(files)
}

/// Whether `dir` is a recording rather than a folder of images.
fn is_recording(dir: &Path) -> bool {
    dir.join("mav0").is_dir() || dir.join("cam0").join("data").is_dir()
}

/// What to enhance, and where each result goes.
fn jobs(input: &Path, out: &Path) -> anyhow::Result<Vec<Job>> {
    if input.is_file() && !crate::io::bag::is_bag(input) {
        return Ok(vec![Job {
            camera: None,
            input: ImageSource::File(input.to_path_buf()),
            stem: stem(input),
            output: out.join(format!("{}.png", stem(input))),
        }]);
    }
    if !input.is_dir() && !crate::io::bag::is_bag(input) {
        return Err(bad_input(input, "no such image or folder"));
    }
    let jobs: Vec<Job> = if is_recording(input) || crate::io::bag::is_bag(input) {
        let (rec, _) = crate::io::read_recording(input, &BagTopics::default(), Medium::Air)
            .map_err(|e| bad_input(&e.path, &e.kind))?;
        rec.cameras
            .iter()
            .flat_map(|cam| {
                cam.entries.iter().enumerate().map(move |(i, e)| Job {
                    camera: Some((cam.name.clone(), i, e.t_ns)),
                    input: e.source.clone(),
                    stem: e.source.stem(e.t_ns),
                    output: out
                        .join(&cam.name)
                        .join(format!("{}.png", e.source.stem(e.t_ns))),
                })
            })
            .collect()
    } else {
        folder_images(input)?
            .into_iter()
            .map(|p| Job {
                camera: None,
                stem: stem(&p),
                output: out.join(format!("{}.png", stem(&p))),
                input: ImageSource::File(p),
            })
            .collect()
    };
    if jobs.is_empty() {
        return Err(bad_input(input, "holds no images"));
    }
    Ok(jobs)
}

/// The reference of `stem` in `dir`: the same stem with any image extension.
fn reference_for(dir: &Path, stem: &str, references: &[PathBuf]) -> anyhow::Result<PathBuf> {
    references
        .iter()
        .find(|p| self::stem(p) == stem)
        .cloned()
        .ok_or_else(|| bad_input(dir, format!("holds no reference image named {stem}")))
}

fn write_png(image: &image::DynamicImage, path: &Path) -> anyhow::Result<()> {
    let mut bytes = Vec::with_capacity(image.as_bytes().len() / 2);
    PngEncoder::new_with_quality(&mut bytes, CompressionType::Fast, FilterType::Sub).write_image(
        image.as_bytes(),
        image.width(),
        image.height(),
        image.color().into(),
    )?;
    crate::io::atomic::write_bytes_atomic(path, &bytes)
        .map_err(|e| anyhow::Error::new(e).context(path.display().to_string()))
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 { f64::NAN } else { sum / n as f64 }
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_unstable_by(f64::total_cmp);
    let n = values.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => values[n / 2],
        _ => (values[n / 2 - 1] + values[n / 2]) / 2.0,
    }
}

impl Args {
    pub fn run(&self) -> anyhow::Result<()> {
        if self.study {
            return self.study();
        }
        let (Some(method), Some(out)) = (self.method, self.out.as_ref()) else {
            return Err(bad_argument("--method and --out are needed (or --study)"));
        };
        self.enhance(method, out)
    }

    fn study(&self) -> anyhow::Result<()> {
        use crate::eval::matching::{StudyError, StudyParams, matching_study};
        let methods: Vec<Method> = if self.methods.is_empty() {
            Method::per_frame()
        } else {
            self.methods.clone()
        };
        let params = EnhanceParams::default();
        let mut rows = Vec::new();
        // The table's lines go to stdout as each method ends; the bar counts the methods.
        let bar = super::progress::bar(
            super::progress::visible(self.quiet, self.json),
            "study",
            "methods",
        );
        bar.set_length(methods.len() as u64);
        for method in methods {
            bar.set_message(method.name());
            // Every method's parameters are the defaults, which run: an error here would be
            // a defect, so it ends the run instead of passing images through.
            let probe = image::DynamicImage::ImageLuma8(image::GrayImage::new(16, 16));
            enhance(&probe, method, &params).map_err(bad_argument)?;
            let run = |img: &image::DynamicImage| {
                enhance(img, method, &params).unwrap_or_else(|_| img.clone())
            };
            let result = matching_study(&self.input, &run, &StudyParams::default()).map_err(
                |e| match e {
                    StudyError::BadParameter { .. } => bad_argument(e),
                    other => bad_input(&self.input, other),
                },
            )?;
            if !self.json {
                let cells: Vec<String> = result
                    .intervals
                    .iter()
                    .map(|i| {
                        let err = i
                            .error_rate
                            .map_or_else(|| "-".to_string(), |e| format!("{:.3}", e));
                        format!(
                            "@{}: success {:.2}, {:.1} matches, errors {err}",
                            i.interval, i.success_rate, i.mean_matches
                        )
                    })
                    .collect();
                bar.suspend(|| println!("{method:>16}  {}", cells.join("  ")));
            }
            rows.push(StudyRow { method, result });
            bar.inc(1);
        }
        bar.finish_and_clear();
        if self.json {
            println!("{}", serde_json::json!({ "study": rows }));
        }
        Ok(())
    }

    fn enhance(&self, method: Method, out: &Path) -> anyhow::Result<()> {
        if self.repeat == 0 {
            return Err(bad_argument("--repeat 0: at least 1"));
        }
        if out.exists() && !out.is_dir() {
            return Err(bad_input(out, "exists and is not a folder"));
        }
        let jobs = jobs(&self.input, out)?;
        let references = match &self.reference {
            Some(dir) if dir.is_dir() => Some((dir, folder_images(dir)?)),
            Some(dir) => return Err(bad_input(dir, "no such folder")),
            None => None,
        };
        let params = EnhanceParams::default();
        let truth = if method == Method::Iamf {
            sediment_truth(&self.input)?
        } else {
            None
        };
        let mut sediment = truth.as_ref().map(|_| SedimentScore::default());
        // A recording's cameras are streams; any other image is judged alone.
        let mut streams: std::collections::HashMap<String, StreamEnhancer> =
            std::collections::HashMap::new();
        let mut pass_ms = vec![0.0; self.repeat];
        let mut scores = Vec::with_capacity(jobs.len());
        let bar = super::progress::bar(
            super::progress::visible(self.quiet, self.json),
            method.name(),
            "images",
        );
        bar.set_length(jobs.len() as u64);
        for job in &jobs {
            bar.inc(1);
            let img = job.input.read().map_err(|e| bad_input(&e.path, &e.kind))?;
            let reference = match &references {
                Some((dir, files)) => {
                    let path = reference_for(dir, &job.stem, files)?;
                    Some((
                        read_image(&path).map_err(|e| bad_input(&e.path, &e.kind))?,
                        path,
                    ))
                }
                None => None,
            };
            let mut alone = StreamEnhancer::new(method, params);
            let (stream, t_ns) = match &job.camera {
                Some((camera, _, t_ns)) => (
                    streams
                        .entry(camera.clone())
                        .or_insert_with(|| StreamEnhancer::new(method, params)),
                    *t_ns,
                ),
                None => (&mut alone, 0),
            };
            let mut out = None;
            let mut times = Vec::with_capacity(self.repeat);
            for pass in &mut pass_ms {
                let start = Instant::now();
                let result = stream.enhance(&img, t_ns).map_err(bad_argument)?;
                let ms = start.elapsed().as_secs_f64() * 1e3;
                *pass += ms;
                times.push(ms);
                out = Some(result);
            }
            let verdict = stream.last_verdict();
            if let (Some(score), Some(truth), Some((camera, index, _)), Some(v)) = (
                sediment.as_mut(),
                truth.as_ref(),
                job.camera.as_ref(),
                verdict,
            ) {
                let holds = truth.get(camera).is_some_and(|f| f.contains(index));
                score.add(v.sediment, holds);
            }
            let Some(out) = out else { continue };
            if let Some(dir) = job.output.parent() {
                std::fs::create_dir_all(dir).map_err(|e| bad_input(dir, e))?;
            }
            write_png(&out, &job.output)?;
            let (p, s) = match &reference {
                Some((r, path)) => {
                    // The reference in the output's kind (a colour reference of a gray input
                    // is compared in gray).
                    let r = if out.color().has_color() {
                        image::DynamicImage::ImageRgb8(r.to_rgb8())
                    } else {
                        image::DynamicImage::ImageLuma8(r.to_luma8())
                    };
                    (
                        Some(psnr(&r, &out).map_err(|e| bad_input(path, e))?),
                        Some(ssim(&r, &out).map_err(|e| bad_input(path, e))?),
                    )
                }
                None => (None, None),
            };
            scores.push(ImageScore {
                name: match &job.input {
                    ImageSource::File(path) => path
                        .file_name()
                        .map(|n| n.to_string_lossy().into_owned())
                        .unwrap_or_default(),
                    ImageSource::Bag(_) => format!("{}.png", job.stem),
                },
                ms: median(times),
                scores: Scores {
                    psnr: p,
                    ssim: s,
                    mean_gradient: mean_gradient(&out),
                    uciqe: uciqe(&out),
                    uiqm: uiqm(&out).uiqm,
                },
                sediment: verdict.map(|v| v.sediment),
                sediment_fraction: verdict.and_then(|v| v.weighted_fraction),
            });
        }
        bar.finish_and_clear();
        let n = scores.len();
        let scored = references.is_some();
        let report = Report {
            method,
            images: n,
            ms_per_image: median(pass_ms.iter().map(|t| t / n.max(1) as f64).collect()),
            repeat: self.repeat,
            scores: Scores::mean(&scores, scored),
            sediment: sediment.map(SedimentScore::finish),
            per_image: scores,
        };
        if self.json {
            println!("{}", serde_json::to_string(&report)?);
        } else {
            let refs = match (report.scores.psnr, report.scores.ssim) {
                (Some(p), Some(s)) => format!(", PSNR {p:.2} dB, SSIM {s:.4}"),
                _ => String::new(),
            };
            println!(
                "{}: {} images into {} in {:.2} ms each{refs}; mean gradient {:.2}, UCIQE {:.4}, UIQM {:.3}",
                report.method,
                report.images,
                out.display(),
                report.ms_per_image,
                report.scores.mean_gradient,
                report.scores.uciqe,
                report.scores.uiqm
            );
            if let Some(s) = &report.sediment {
                let pct = |v: Option<f64>| {
                    v.map_or_else(|| "-".into(), |v| format!("{:.1} %", 100.0 * v))
                };
                println!(
                    "sediment classifier against sim.json: {} frames, accuracy {}, precision {}, recall {}",
                    s.frames,
                    pct(Some(s.accuracy)),
                    pct(s.precision),
                    pct(s.recall)
                );
            }
        }
        Ok(())
    }
}
