//! Diver motion: a smooth (C-infinity) 6-DOF trajectory of the rig's body frame along a transect.
//!
//! Position: `x = x0 + v t + surge(t)`, `y = sway(t)`, `z = z0 + heave(t)`, each a sum of
//! sinusoids; orientation `world_from_body = Rz(yaw) Ry(pitch) Rx(roll)` with each angle a sum
//! of sinusoids (slow wobble plus a faster fin-kick component). Because every term is analytic,
//! velocity, acceleration and body angular rate are exact, and so are the simulated IMU samples.
//!
//! Body angular rate for ZYX Euler angles (roll r, pitch p, yaw y):
//! `w = [r' - y' sin p, p' cos r + y' cos p sin r, -p' sin r + y' cos p cos r]` in the
//! diver's frame (x along the transect, z up); the rig is held in that frame with a fixed
//! `mount` rotation, so `world_from_body = world_from_diver * mount` and
//! `w_body = mount^-1 w`. [`mount_looking_down`] picks the mount that points cam0 straight down
//! with the top of its image forward, whatever the rig's body frame.
//!
//! Jolts ([`Jolt`], issue 5): a knock that the diver absorbs, added to the roll angle and the
//! sway as the bump `b(t) = sin^4(pi s)`, `s = (t - t_c) / D + 1/2` for `0 <= s <= 1` (zero
//! outside), so the roll gains `roll_rad b(t)` and the sway `sway_m b(t)`. The bump is C^3 (value
//! and first three derivatives vanish at both ends), so velocity, acceleration and body rate stay
//! exact: `b' = 4 sin^3 cos (pi / D)` and `b'' = (12 sin^2 cos^2 - 4 sin^4) (pi / D)^2`.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, RngExt};

/// One sinusoid `amp sin(omega t + phase)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Harmonic {
    pub amp: f64,
    pub omega_rad_s: f64,
    pub phase_rad: f64,
}

impl Harmonic {
    fn random(rng: &mut impl Rng, amp: f64, period_s: (f64, f64)) -> Self {
        let period = rng.random_range(period_s.0..period_s.1);
        Self {
            amp: amp * rng.random_range(0.6..1.0),
            omega_rad_s: std::f64::consts::TAU / period,
            phase_rad: rng.random_range(0.0..std::f64::consts::TAU),
        }
    }

    /// Value, first and second derivative at `t`.
    #[inline]
    fn eval(&self, t: f64) -> [f64; 3] {
        let a = self.omega_rad_s * t + self.phase_rad;
        let (s, c) = a.sin_cos();
        let w = self.omega_rad_s;
        [self.amp * s, self.amp * w * c, -self.amp * w * w * s]
    }
}

fn sum(hs: &[Harmonic], t: f64) -> [f64; 3] {
    hs.iter().fold([0.0; 3], |acc, h| {
        let v = h.eval(t);
        [acc[0] + v[0], acc[1] + v[1], acc[2] + v[2]]
    })
}

/// A smooth knock centred at `centre_s`: roll (about the diver's forward axis) and sway
/// (lateral) rise from zero to their peak at the centre and return to zero, over `duration_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jolt {
    pub centre_s: f64,
    pub duration_s: f64,
    /// Peak extra roll.
    pub roll_rad: f64,
    /// Peak extra sway (the diver's y, to the left of the transect).
    pub sway_m: f64,
}

impl Jolt {
    /// The jolt of issue 5 centred at `centre_s`: 17 deg of roll and 20 cm of sway over 1.0 s,
    /// so that it fits with margin inside a 1.5 s blackout centred on it.
    pub fn at(centre_s: f64) -> Self {
        Self {
            centre_s,
            duration_s: 1.0,
            roll_rad: 17_f64.to_radians(),
            sway_m: 0.20,
        }
    }

    /// The bump `sin^4(pi s)` and its first and second time derivatives at `t`.
    #[inline]
    pub fn bump(&self, t: f64) -> [f64; 3] {
        let s = (t - self.centre_s) / self.duration_s + 0.5;
        if !(0.0..=1.0).contains(&s) {
            return [0.0; 3];
        }
        let k = std::f64::consts::PI / self.duration_s;
        let (sn, cs) = (std::f64::consts::PI * s).sin_cos();
        let (s2, c2) = (sn * sn, cs * cs);
        [
            s2 * s2,
            4.0 * s2 * sn * cs * k,
            (12.0 * s2 * c2 - 4.0 * s2 * s2) * k * k,
        ]
    }
}

/// How strongly the diver moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionParams {
    pub speed_m_s: f64,
    /// Height of the body frame above the mean sand level.
    pub altitude_m: f64,
    pub sway_m: f64,
    pub heave_m: f64,
    pub surge_m: f64,
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
    /// A turn on the spot before the swim (0: none): the diver starts turned by
    /// [`SPIN_RAD`] of yaw, turns back over this long (s) while holding the place (the forward
    /// speed ramps up only around its end, see [`forward_ramp`]), then swims the transect.
    pub spin_start_s: f64,
}

/// The yaw the diver turns through on the spot (rad) in a spin start.
pub const SPIN_RAD: f64 = std::f64::consts::FRAC_PI_2;
/// How long the forward speed takes to ramp up at the end of a spin start (s).
pub const SPIN_RAMP_S: f64 = 1.0;

/// Smootherstep `6u⁵ - 15u⁴ + 10u³` on `[0, 1]` (0 below, 1 above) and its first two
/// derivatives in `u`.
fn smootherstep(u: f64) -> [f64; 3] {
    if u <= 0.0 {
        return [0.0; 3];
    }
    if u >= 1.0 {
        return [1.0, 0.0, 0.0];
    }
    let (u2, u3) = (u * u, u * u * u);
    [
        u3 * (10.0 - 15.0 * u + 6.0 * u2),
        30.0 * u2 * (1.0 - u) * (1.0 - u),
        60.0 * u * (1.0 - 3.0 * u + 2.0 * u2),
    ]
}

/// The distance travelled at unit forward speed by `t_s` (and its two time derivatives) when
/// the speed ramps from 0 to 1 with a smootherstep over [`SPIN_RAMP_S`] centred at `end_s`:
/// with `u = (t - end) / D + 1/2`, `x = D ∫₀ᵘ s = D (u⁶ - 3u⁵ + 5u⁴/2)` inside the ramp and
/// `D (1/2 + u - 1)` after it.
pub fn forward_ramp(t_s: f64, end_s: f64) -> [f64; 3] {
    let d = SPIN_RAMP_S;
    let u = (t_s - end_s) / d + 0.5;
    let s = smootherstep(u);
    let x = if u <= 0.0 {
        0.0
    } else if u >= 1.0 {
        d * (u - 0.5)
    } else {
        d * u.powi(4) * (u * u - 3.0 * u + 2.5)
    };
    [x, s[0], s[1] / d]
}

impl Default for MotionParams {
    fn default() -> Self {
        Self {
            speed_m_s: 0.25,
            altitude_m: 1.63,
            sway_m: 0.15,
            heave_m: 0.08,
            surge_m: 0.05,
            roll_rad: 6_f64.to_radians(),
            pitch_rad: 4_f64.to_radians(),
            yaw_rad: 5_f64.to_radians(),
            spin_start_s: 0.0,
        }
    }
}

/// The body's state at one instant, exact.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyState {
    pub world_from_body: Isometry3<f64>,
    pub velocity_in_world_m_s: Vector3<f64>,
    pub accel_in_world_m_s2: Vector3<f64>,
    pub angular_rate_in_body_rad_s: Vector3<f64>,
}

/// A seeded diver trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct DiverMotion {
    pub params: MotionParams,
    /// `diver_from_body`: how the rig's body frame is held.
    pub mount: UnitQuaternion<f64>,
    surge: Vec<Harmonic>,
    sway: Vec<Harmonic>,
    heave: Vec<Harmonic>,
    roll: Vec<Harmonic>,
    pitch: Vec<Harmonic>,
    yaw: Vec<Harmonic>,
    /// Knocks added on top of the harmonic motion (none by default).
    pub jolts: Vec<Jolt>,
}

impl DiverMotion {
    /// A trajectory drawn from `rng`, the body held with `mount` (`diver_from_body`).
    pub fn random(params: MotionParams, mount: UnitQuaternion<f64>, rng: &mut impl Rng) -> Self {
        let mut three = |amp: f64| {
            vec![
                Harmonic::random(rng, amp * 0.7, (6.0, 11.0)),
                Harmonic::random(rng, amp * 0.3, (2.5, 4.5)),
                Harmonic::random(rng, amp * 0.08, (0.9, 1.6)),
            ]
        };
        Self {
            surge: three(params.surge_m),
            sway: three(params.sway_m),
            heave: three(params.heave_m),
            roll: three(params.roll_rad),
            pitch: three(params.pitch_rad),
            yaw: three(params.yaw_rad),
            params,
            mount,
            jolts: Vec::new(),
        }
    }

    /// The same trajectory with `jolts` added.
    pub fn with_jolts(mut self, jolts: Vec<Jolt>) -> Self {
        self.jolts = jolts;
        self
    }

    /// Position, velocity, acceleration, orientation and body rate at `t_s` (seconds from the
    /// start of the dive).
    pub fn state(&self, t_s: f64) -> BodyState {
        let (sx, mut sy, sz) = (
            sum(&self.surge, t_s),
            sum(&self.sway, t_s),
            sum(&self.heave, t_s),
        );
        let mut roll = sum(&self.roll, t_s);
        for jolt in &self.jolts {
            let b = jolt.bump(t_s);
            for d in 0..3 {
                sy[d] += jolt.sway_m * b[d];
                roll[d] += jolt.roll_rad * b[d];
            }
        }
        let v = self.params.speed_m_s;
        // Forward: `v t`, or with a spin start the ramped distance.
        let spin = self.params.spin_start_s;
        let forward = if spin > 0.0 {
            forward_ramp(t_s, spin).map(|f| v * f)
        } else {
            [v * t_s, v, 0.0]
        };
        let position = Vector3::new(forward[0] + sx[0], sy[0], self.params.altitude_m + sz[0]);
        let velocity = Vector3::new(forward[1] + sx[1], sy[1], sz[1]);
        let accel = Vector3::new(forward[2] + sx[2], sy[2], sz[2]);
        let [r, rd, _] = roll;
        let [p, pd, _] = sum(&self.pitch, t_s);
        let [mut y, mut yd, _] = sum(&self.yaw, t_s);
        if spin > 0.0 {
            // Turned by -SPIN_RAD at the start, back to the transect's heading at `spin`.
            let g = smootherstep(t_s / spin);
            y -= SPIN_RAD * (1.0 - g[0]);
            yd += SPIN_RAD * g[1] / spin;
        }
        let rotation = UnitQuaternion::from_euler_angles(r, p, y) * self.mount;
        let (sr, cr) = r.sin_cos();
        let (sp, cp) = p.sin_cos();
        let rate_in_diver = Vector3::new(
            rd - yd * sp,
            pd * cr + yd * cp * sr,
            -pd * sr + yd * cp * cr,
        );
        let rate = self.mount.inverse() * rate_in_diver;
        BodyState {
            world_from_body: Isometry3::from_parts(Translation3::from(position), rotation),
            velocity_in_world_m_s: velocity,
            accel_in_world_m_s2: accel,
            angular_rate_in_body_rad_s: rate,
        }
    }
}

/// The mount (`diver_from_body`) that makes a camera with extrinsic `body_from_cam` look
/// straight down (camera z = -world z) with the top of its image forward (camera -y = +x).
pub fn mount_looking_down(body_from_cam: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    // Columns: the camera's x, y, z axes in the diver's frame.
    let diver_from_cam = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
        0.0, -1.0, 0.0, //
        -1.0, 0.0, 0.0, //
        0.0, 0.0, -1.0,
    ));
    UnitQuaternion::from_rotation_matrix(&diver_from_cam) * body_from_cam.inverse()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::ChaCha8Rng;

    #[test]
    fn derivatives_match_finite_differences() {
        let mount = UnitQuaternion::from_euler_angles(0.3, -1.2, 2.0);
        let m = DiverMotion::random(
            MotionParams::default(),
            mount,
            &mut ChaCha8Rng::seed_from_u64(4),
        );
        let h = 1e-4;
        for k in 0..50 {
            let t = k as f64 * 0.37;
            let s = m.state(t);
            let (a, b) = (m.state(t - h), m.state(t + h));
            let v_fd = (b.world_from_body.translation.vector
                - a.world_from_body.translation.vector)
                / (2.0 * h);
            assert!((v_fd - s.velocity_in_world_m_s).norm() < 1e-6);
            let acc_fd = (b.velocity_in_world_m_s - a.velocity_in_world_m_s) / (2.0 * h);
            assert!((acc_fd - s.accel_in_world_m_s2).norm() < 1e-6);
            // Body rate: R(t)^T R(t+h) ~ Exp(w h).
            let rel = a.world_from_body.rotation.inverse() * b.world_from_body.rotation;
            let w_fd = rel.scaled_axis() / (2.0 * h);
            assert!(
                (w_fd - s.angular_rate_in_body_rad_s).norm() < 1e-6,
                "{w_fd} vs {}",
                s.angular_rate_in_body_rad_s
            );
        }
    }

    /// Velocity, acceleration and body rate equal central differences of the states at `times`.
    fn assert_exact_derivatives(m: &DiverMotion, times: impl Iterator<Item = f64>) {
        let h = 1e-4;
        for t in times {
            let s = m.state(t);
            let (a, b) = (m.state(t - h), m.state(t + h));
            let v_fd = (b.world_from_body.translation.vector
                - a.world_from_body.translation.vector)
                / (2.0 * h);
            assert!((v_fd - s.velocity_in_world_m_s).norm() < 1e-6, "t = {t}");
            let acc_fd = (b.velocity_in_world_m_s - a.velocity_in_world_m_s) / (2.0 * h);
            assert!((acc_fd - s.accel_in_world_m_s2).norm() < 1e-5, "t = {t}");
            let rel = a.world_from_body.rotation.inverse() * b.world_from_body.rotation;
            let w_fd = rel.scaled_axis() / (2.0 * h);
            assert!(
                (w_fd - s.angular_rate_in_body_rad_s).norm() < 1e-6,
                "t = {t}"
            );
        }
    }

    #[test]
    fn spin_start_derivatives_match_finite_differences_and_it_turns_on_the_spot() {
        let params = MotionParams {
            spin_start_s: 2.5,
            ..MotionParams::default()
        };
        let mount = UnitQuaternion::from_euler_angles(0.3, -1.2, 2.0);
        let m = DiverMotion::random(params, mount, &mut ChaCha8Rng::seed_from_u64(4));
        assert_exact_derivatives(&m, (0..=200).map(|k| 0.01 + k as f64 * 0.0213));
        // Before the ramp the diver holds the place (only the sway and bob move it); after, it
        // swims at the transect's speed, heading as without the spin.
        let forward = |t: f64| forward_ramp(t, 2.5);
        assert_eq!(forward(1.9), [0.0; 3]);
        assert!((forward(4.0)[0] - 1.5).abs() < 1e-12);
        assert_eq!(forward(4.0)[1], 1.0);
        let plain = DiverMotion::random(
            MotionParams::default(),
            mount,
            &mut ChaCha8Rng::seed_from_u64(4),
        );
        let (a, b) = (m.state(3.5), plain.state(3.5));
        assert!(
            a.world_from_body
                .rotation
                .angle_to(&b.world_from_body.rotation)
                < 1e-12
        );
        let start = m.state(0.0).world_from_body.rotation;
        let turned = plain.state(0.0).world_from_body.rotation;
        assert!((start.angle_to(&turned) - SPIN_RAD).abs() < 1e-9);
    }

    #[test]
    fn jolt_derivatives_match_finite_differences() {
        let mount = UnitQuaternion::from_euler_angles(0.3, -1.2, 2.0);
        let base = DiverMotion::random(
            MotionParams::default(),
            mount,
            &mut ChaCha8Rng::seed_from_u64(4),
        );
        let m = base.clone().with_jolts(vec![Jolt::at(2.0), Jolt::at(2.7)]);
        assert_exact_derivatives(&m, (0..=120).map(|k| 1.3 + k as f64 * 0.0177));
        // The bump peaks at its centre and vanishes outside its duration.
        let jolt = Jolt::at(2.0);
        assert_eq!(jolt.bump(2.0)[0], 1.0);
        assert_eq!(jolt.bump(1.49), [0.0; 3]);
        assert_eq!(jolt.bump(2.51), [0.0; 3]);
        let sway = |mo: &DiverMotion, t: f64| mo.state(t).world_from_body.translation.y;
        assert!((sway(&m, 2.0) - sway(&base, 2.0) - 0.20).abs() < 1e-12);
        assert_eq!(sway(&m, 1.2), sway(&base, 1.2));
        // 17 deg about the diver's forward axis at the peak.
        let d = base.state(2.0).world_from_body.rotation.inverse()
            * m.state(2.0).world_from_body.rotation;
        assert!((d.angle().to_degrees() - 17.0).abs() < 1e-9);
    }

    #[test]
    fn mount_points_the_camera_down() {
        let body_from_cam = UnitQuaternion::from_euler_angles(1.0, 0.2, -0.7);
        let world_from_cam = mount_looking_down(&body_from_cam) * body_from_cam;
        assert!((world_from_cam * Vector3::z() + Vector3::z()).norm() < 1e-12);
        assert!((world_from_cam * -Vector3::y() - Vector3::x()).norm() < 1e-12);
        // The AQUASENSOR body frame is already held level.
        let rig = crate::rig::rigfile::Rig::load("aquasensor-v1").unwrap();
        let mount = mount_looking_down(&rig.calib.cameras[0].body_from_cam.rotation);
        assert!(mount.angle() < 1e-9);
    }
}
