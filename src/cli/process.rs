//! `reefmap process INPUT --out DIR [--rig RIG] [--calib FILE] [--mode trinocular|stereo|mono] [--camera N]
//! [--enhance METHOD] [--gt FILE]`:
//! the main job on an EuRoC/ASL folder or a ROS 2 bag (a simulated dive or a real recording): stereo,
//! trinocular or monocular visual odometry, written as `trajectory.tum` (body frame), `trajectory_cam0.tum`,
//! `frames.csv` (per-frame status) and `summary.json`. The job itself is [`crate::job`]; this
//! file parses the flags, shows the progress and prints the outcome.

use std::path::PathBuf;

use super::progress::{JobProgress, visible};
use crate::enhance::Method;
use crate::io::calib_files::CalibFormat;
use crate::job::JobConfig;
use crate::rig::rigfile::Mode;

/// Process a recording into a trajectory.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// An EuRoC/ASL folder (holding `mav0/`, or `mav0/` itself), or a ROS 2 bag: an `.mcap`
    /// file, or a rosbag2 folder (`metadata.yaml` and its `.mcap` files).
    pub input: PathBuf,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// The rig: a shipped rig (aquasensor-v1, aquasensor-v2, euroc, rov-mono) or a rig file
    /// (`.toml`). Its folder or topic names say where the cameras and the IMU are, its mode is
    /// the default mode, and its calibration is used when the recording carries none.
    #[arg(long, value_name = "RIG")]
    pub rig: Option<String>,
    /// Calibration to use instead of the recording's own: a reefmap, Kalibr, OpenCV, ROS
    /// CameraInfo or EuRoC `sensor.yaml` file, or an EuRoC/ASL folder (its `sensor.yaml` files).
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// The format of `--calib` (default: detected).
    #[arg(long, value_enum, default_value_t = CalibFormat::Auto)]
    pub calib_format: CalibFormat,
    /// Processing mode (default: what the cameras allow).
    #[arg(long, value_enum)]
    pub mode: Option<Mode>,
    /// The camera of the monocular mode (`--mode mono`; default cam0).
    #[arg(long)]
    pub camera: Option<usize>,
    /// Largest disparity searched (rectified pixels). Default from the calibration: enough
    /// for surfaces 1 m from the reference camera (`f b / 1 m`, at least 63, at most 255).
    #[arg(long)]
    pub max_disp: Option<u32>,
    /// Enhance every camera's images with this method before rectification (the time is
    /// `stage_ms.enhance`); colour images are enhanced in colour, then turned gray.
    #[arg(long, value_enum, default_value_t = Method::None)]
    pub enhance: Method,
    /// Vision only: no gyro, accelerometer or orientation sensor (the baseline).
    #[arg(long)]
    pub no_imu: bool,
    /// Ground truth (TUM) to score against, when the recording carries none.
    #[arg(long)]
    pub gt: Option<PathBuf>,
    /// A bag's camera image topics, cam0 first (default: the `/camN/...` image topics, or
    /// the bag's one image topic).
    #[arg(long, value_delimiter = ',', value_name = "TOPIC,...")]
    pub camera_topics: Vec<String>,
    /// A bag's IMU topic (default: `/imu0`, or the bag's one `sensor_msgs/msg/Imu` topic).
    #[arg(long, value_name = "TOPIC")]
    pub imu_topic: Option<String>,
    /// A bag's ground-truth topic (`geometry_msgs/msg/PoseStamped`, the body in the world;
    /// default `/gt/pose`).
    #[arg(long, value_name = "TOPIC")]
    pub gt_topic: Option<String>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Print `summary.json` on stdout.
    #[arg(long)]
    pub json: bool,
}

impl Args {
    /// The job these flags ask for.
    pub fn config(&self) -> JobConfig {
        JobConfig {
            input: self.input.clone(),
            out: self.out.clone(),
            topics: crate::io::bag::BagTopics {
                cameras: self.camera_topics.clone(),
                imu: self.imu_topic.clone(),
                ground_truth: self.gt_topic.clone(),
                ..crate::io::bag::BagTopics::default()
            },
            rig: self.rig.clone(),
            calib: self.calib.clone(),
            calib_format: self.calib_format,
            mode: self.mode,
            max_disp: self.max_disp,
            enhance: self.enhance,
            no_imu: self.no_imu,
            gt: self.gt.clone(),
            camera: self.camera,
        }
    }

    pub fn run(&self) -> anyhow::Result<()> {
        let progress = JobProgress::new(visible(self.quiet, self.json));
        let summary = crate::job::run(&self.config(), &progress);
        progress.finish();
        let summary = summary?;
        if self.json {
            println!("{}", serde_json::to_string(&summary)?);
        } else if !self.quiet {
            println!(
                "{} frames in {:.1} s ({:.1} fps), {} lost",
                summary.frames, summary.wall_s, summary.fps, summary.tracking_lost_frames
            );
            if let Some(why) = &summary.not_initialised {
                println!("not initialised: {why}");
            }
            if let Some(a) = summary.ate {
                println!(
                    "ATE RMSE {:.4} m over {:.2} m of path ({:.2} %)",
                    a.ate_rmse_m, a.path_length_m, a.ate_percent_of_path
                );
            }
        }
        Ok(())
    }
}
