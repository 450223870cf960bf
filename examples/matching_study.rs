//! The feature-matching study ([`reefmap::eval::matching`]) on an EuRoC/ASL folder without
//! enhancement, printed as JSON; given a CSV of matches found elsewhere (OpenCV, say), their
//! error rate against the folder's truth instead, so that two matchers are judged alike.
//!
//! ```text
//! cargo run --release --example matching_study -- DIR
//! cargo run --release --example matching_study -- DIR MATCHES.csv
//! cargo run --release --example matching_study -- --time IMAGE
//! ```
//!
//! `--time IMAGE`: the median of 30 ORB extractions (default parameters) of the image in gray.
//!
//! `MATCHES.csv`: one match a line, `k,k2,xa,ya,xb,yb`: camera 0's frame indices (in time
//! order) and the two keypoints in level-0 pixels (pixel centres at integer coordinates).

use std::path::Path;
use std::process::ExitCode;

use anyhow::{Context, bail};
use nalgebra::Vector2;
use reefmap::eval::matching::{StudyParams, matching_study, read_truth};
use reefmap::io::euroc::{ReadOptions, read_euroc};

fn main() -> anyhow::Result<ExitCode> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(dir) = args.first().map(Path::new) else {
        bail!("usage: matching_study DIR [MATCHES.csv]");
    };
    let params = StudyParams::default();
    if args[0] == "--time" {
        let path = args.get(1).context("--time IMAGE")?;
        let gray = image::open(path).with_context(|| path.clone())?.to_luma8();
        let mut ms = Vec::new();
        let mut features = 0;
        for _ in 0..30 {
            let t = std::time::Instant::now();
            features = reefmap::track::orb::orb_features(&gray, &params.orb)?.len();
            ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        ms.sort_by(f64::total_cmp);
        println!(
            "{{\"width\": {}, \"height\": {}, \"features\": {features}, \"median_ms\": {:.2}, \"min_ms\": {:.2}}}",
            gray.width(),
            gray.height(),
            ms[ms.len() / 2],
            ms[0]
        );
        return Ok(ExitCode::SUCCESS);
    }
    let Some(csv) = args.get(1) else {
        let identity = |img: &image::DynamicImage| img.clone();
        let result = matching_study(dir, &identity, &params)?;
        println!("{}", serde_json::to_string_pretty(&result)?);
        return Ok(ExitCode::SUCCESS);
    };
    let recording = read_euroc(dir, &ReadOptions::default())?;
    let entries = &recording.cameras[0].entries;
    let fallback = recording.cameras[0].calibration.as_ref().map(|c| &c.camera);
    let truth = read_truth(dir, fallback)?.context("the folder has no truth")?;
    let text = std::fs::read_to_string(csv).with_context(|| csv.clone())?;
    // interval -> (matches, checked, errors)
    let mut per_interval = std::collections::BTreeMap::<usize, (usize, usize, usize)>::new();
    for (n, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let f: Vec<f64> = line
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .with_context(|| format!("{csv}:{}", n + 1))?;
        let [k, k2, xa, ya, xb, yb] = f[..] else {
            bail!("{csv}:{}: 6 fields expected", n + 1);
        };
        let (k, k2) = (k as usize, k2 as usize);
        let (Some(a), Some(b)) = (entries.get(k), entries.get(k2)) else {
            bail!("{csv}:{}: no frame {k} or {k2}", n + 1);
        };
        let entry = per_interval.entry(k2 - k).or_default();
        entry.0 += 1;
        let (Some(pa), Some(pb)) = (truth.pose_at(a.t_ns), truth.pose_at(b.t_ns)) else {
            continue;
        };
        if let Some(error) = truth.is_error(
            &pa,
            &Vector2::new(xa, ya),
            &pb,
            &Vector2::new(xb, yb),
            params.error_px,
        ) {
            entry.1 += 1;
            entry.2 += usize::from(error);
        }
    }
    let rows: Vec<_> = per_interval
        .iter()
        .map(|(d, (m, c, e))| {
            serde_json::json!({
                "interval": d, "matches": m, "checked_matches": c, "error_matches": e,
                "error_rate": if *c > 0 { Some(*e as f64 / *c as f64) } else { None },
            })
        })
        .collect();
    println!("{}", serde_json::to_string_pretty(&rows)?);
    Ok(ExitCode::SUCCESS)
}
