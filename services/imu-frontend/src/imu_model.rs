//! The paper's IMU error model (Shatilov & Nagin 2012, eq. 1-2, Table 1), applied to sensor
//! increments.
//!
//! Eq. (1): measured rate `w~ = (I + m_g) W + b_g + n_g`, specific force
//! `a~ = (I + m_a) A + b_a + n_a`, body (IMU) axes X forward, Y right, Z down. Applied to
//! increments over an interval `dt`:
//!
//! ```text
//! dtheta~ = (I + m_g) dtheta + b_g dt + n_g dt      (rad)
//! dv~     = (I + m_a) dv     + b_a dt + n_a dt      (m/s)
//! ```
//!
//! Eq. (2), pivot axis: each `m` is `[[m11,0,0],[m21,m22,m23],[m31,m32,m33]]` (7 free
//! elements: the diagonal is the scale-factor error, the off-diagonal elements are axis
//! misalignments in rad), so the X axis of both triads *is* the IMU X axis.
//!
//! Statistics: the grade table of `navbox_common::imu_grade` (shared with the filter), plus
//! the `imu.*` overrides of the scenario ([`ImuModelConfig::stats`]). Stochastic model: the
//! initial values of `b` and of the free `m` elements are drawn once from `N(0, sigma^2)`;
//! then `b` and the free `m` elements are Wiener processes: before each sample,
//! `x += q sqrt(dt) N(0,1)` with intensity `q` (units per sqrt(s); the grades' rules are
//! 10 % of the 1-sigma value per sqrt(hour) for biases and scale factors, 1 % for
//! misalignments, e.g. tactical gyro bias walk 0.01 deg/h/sqrt(h)). The noise `n` is white
//! Gaussian with the per-sample sigma `sigma_n` at the nominal rate `rate_hz`. For an
//! interval `dt` that differs from `T = 1/rate_hz`, the sample sigma is
//! `sigma_n sqrt(T/dt)`, which keeps the random walk `sigma_n sqrt(T)` fixed. The Allan
//! deviation of the rate is `sigma_n sqrt(T/tau)`.
//!
//! Random streams (`navbox_common::rng::stream(seed, name, 0)`), one per component so that
//! turning one off leaves the others identical: `imu.{gyro,accel}.{bias, scale, misalign,
//! noise, bias-walk, scale-walk, misalign-walk}`.

use nalgebra::{Matrix3, Vector3};
pub use navbox_common::imu_grade::{ImuGrade, ImuStats, TriadStats};
use navbox_common::rng::{self, NavRng};
use navbox_trajectory::ConfigError;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// Fixed initial errors of one triad, replacing the random draws.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FixedErrors {
    /// Initial bias, rad/s | m/s^2.
    pub bias: Option<Vector3<f64>>,
    /// Initial `m` (pivot-axis form).
    pub m: Option<Matrix3<f64>>,
}

impl FixedErrors {
    fn is_zero(&self) -> bool {
        self.m.is_none_or(|m| m == Matrix3::zeros())
            && self.bias.is_none_or(|b| b == Vector3::zeros())
    }
}

fn stats_are_zero(t: &TriadStats) -> bool {
    *t == TriadStats::ZERO
}

/// Resolved IMU error parameters: the statistics (the grade table plus overrides) and any
/// fixed initial errors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuErrorParams {
    /// Nominal sample rate and the statistics (noise sigmas per sample at that rate).
    pub stats: ImuStats,
    pub gyro_fixed: FixedErrors,
    pub accel_fixed: FixedErrors,
}

impl ImuErrorParams {
    /// Random errors with these statistics, nothing fixed.
    pub fn from_stats(stats: ImuStats) -> Self {
        ImuErrorParams {
            stats,
            gyro_fixed: FixedErrors::default(),
            accel_fixed: FixedErrors::default(),
        }
    }
}

/// The `[imu]` section of a scenario (keys reported as `imu.<key>`): the grade, the rate and
/// optional overrides of each statistic. Unset statistics take the grade's value; with
/// `grade = "custom"` every statistic must be set. The result ([`ImuModelConfig::stats`])
/// is what the simulator draws from and what the filter's defaults follow.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuModelConfig {
    /// `"ideal" | "tactical" | "mems" | "custom"` (default `tactical`).
    #[serde(default)]
    pub grade: ImuGrade,
    /// Nominal sample rate, Hz (default 1000): of the simulator, and the rate the nav
    /// computer runs its filter at.
    #[serde(default = "default_rate_hz")]
    pub rate_hz: f64,

    pub gyro_bias_sigma_radps: Option<f64>,
    pub gyro_scale_sigma: Option<f64>,
    pub gyro_misalign_sigma_rad: Option<f64>,
    /// Per sample at `rate_hz`.
    pub gyro_noise_sigma_radps: Option<f64>,
    pub gyro_bias_walk_radps_per_sqrt_s: Option<f64>,
    pub gyro_scale_walk_per_sqrt_s: Option<f64>,
    pub gyro_misalign_walk_rad_per_sqrt_s: Option<f64>,

    pub accel_bias_sigma_mps2: Option<f64>,
    pub accel_scale_sigma: Option<f64>,
    pub accel_misalign_sigma_rad: Option<f64>,
    /// Per sample at `rate_hz`.
    pub accel_noise_sigma_mps2: Option<f64>,
    pub accel_bias_walk_mps2_per_sqrt_s: Option<f64>,
    pub accel_scale_walk_per_sqrt_s: Option<f64>,
    pub accel_misalign_walk_rad_per_sqrt_s: Option<f64>,

    /// Fixed initial gyro bias (replaces the draw), rad/s.
    pub gyro_bias_radps: Option<[f64; 3]>,
    /// Fixed initial gyro `m`, rows; must have m12 = m13 = 0 (pivot axis).
    pub gyro_m: Option<[[f64; 3]; 3]>,
    /// Fixed initial accel bias (replaces the draw), m/s^2.
    pub accel_bias_mps2: Option<[f64; 3]>,
    /// Fixed initial accel `m`, rows; must have m12 = m13 = 0 (pivot axis).
    pub accel_m: Option<[[f64; 3]; 3]>,
}

fn default_rate_hz() -> f64 {
    1000.0
}

/// Highest accepted `imu.rate_hz`, Hz (sample periods stay >= 100 us).
pub const MAX_RATE_HZ: f64 = 10_000.0;

impl ImuModelConfig {
    /// The grade with no overrides.
    pub fn new(grade: ImuGrade) -> Self {
        ImuModelConfig {
            grade,
            rate_hz: default_rate_hz(),
            ..Default::default()
        }
    }

    /// Checks every key; the error names the first bad one (`imu.<key>`).
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.params().map(|_| ())
    }

    /// The IMU's error statistics: the grade's table entry at `rate_hz` with every set
    /// override applied. With `grade = "custom"` a statistic that is not set is an error
    /// naming its key.
    pub fn stats(&self) -> Result<ImuStats, ConfigError> {
        let key = |k: &str| format!("imu.{k}");
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= MAX_RATE_HZ) {
            return Err(ConfigError::key(
                key("rate_hz"),
                format!("must be in (0, {MAX_RATE_HZ}] Hz, got {}", self.rate_hz),
            ));
        }
        let grade = self.grade.stats(self.rate_hz);
        let pick = |k: &str, set: Option<f64>, table: Option<f64>| -> Result<f64, ConfigError> {
            let v = match (set, table) {
                (Some(v), _) | (None, Some(v)) => v,
                (None, None) => {
                    return Err(ConfigError::key(
                        key(k),
                        "must be set: grade \"custom\" has no defaults",
                    ));
                }
            };
            if !(v.is_finite() && v >= 0.0) {
                return Err(ConfigError::key(key(k), "must be finite and >= 0"));
            }
            Ok(v)
        };
        let g = grade.map(|s| s.gyro);
        let a = grade.map(|s| s.accel);
        let gyro = TriadStats {
            bias_sigma: pick(
                "gyro_bias_sigma_radps",
                self.gyro_bias_sigma_radps,
                g.map(|t| t.bias_sigma),
            )?,
            scale_sigma: pick(
                "gyro_scale_sigma",
                self.gyro_scale_sigma,
                g.map(|t| t.scale_sigma),
            )?,
            misalign_sigma_rad: pick(
                "gyro_misalign_sigma_rad",
                self.gyro_misalign_sigma_rad,
                g.map(|t| t.misalign_sigma_rad),
            )?,
            noise_sigma: pick(
                "gyro_noise_sigma_radps",
                self.gyro_noise_sigma_radps,
                g.map(|t| t.noise_sigma),
            )?,
            bias_walk_per_sqrt_s: pick(
                "gyro_bias_walk_radps_per_sqrt_s",
                self.gyro_bias_walk_radps_per_sqrt_s,
                g.map(|t| t.bias_walk_per_sqrt_s),
            )?,
            scale_walk_per_sqrt_s: pick(
                "gyro_scale_walk_per_sqrt_s",
                self.gyro_scale_walk_per_sqrt_s,
                g.map(|t| t.scale_walk_per_sqrt_s),
            )?,
            misalign_walk_rad_per_sqrt_s: pick(
                "gyro_misalign_walk_rad_per_sqrt_s",
                self.gyro_misalign_walk_rad_per_sqrt_s,
                g.map(|t| t.misalign_walk_rad_per_sqrt_s),
            )?,
        };
        let accel = TriadStats {
            bias_sigma: pick(
                "accel_bias_sigma_mps2",
                self.accel_bias_sigma_mps2,
                a.map(|t| t.bias_sigma),
            )?,
            scale_sigma: pick(
                "accel_scale_sigma",
                self.accel_scale_sigma,
                a.map(|t| t.scale_sigma),
            )?,
            misalign_sigma_rad: pick(
                "accel_misalign_sigma_rad",
                self.accel_misalign_sigma_rad,
                a.map(|t| t.misalign_sigma_rad),
            )?,
            noise_sigma: pick(
                "accel_noise_sigma_mps2",
                self.accel_noise_sigma_mps2,
                a.map(|t| t.noise_sigma),
            )?,
            bias_walk_per_sqrt_s: pick(
                "accel_bias_walk_mps2_per_sqrt_s",
                self.accel_bias_walk_mps2_per_sqrt_s,
                a.map(|t| t.bias_walk_per_sqrt_s),
            )?,
            scale_walk_per_sqrt_s: pick(
                "accel_scale_walk_per_sqrt_s",
                self.accel_scale_walk_per_sqrt_s,
                a.map(|t| t.scale_walk_per_sqrt_s),
            )?,
            misalign_walk_rad_per_sqrt_s: pick(
                "accel_misalign_walk_rad_per_sqrt_s",
                self.accel_misalign_walk_rad_per_sqrt_s,
                a.map(|t| t.misalign_walk_rad_per_sqrt_s),
            )?,
        };
        Ok(ImuStats {
            rate_hz: self.rate_hz,
            gyro,
            accel,
        })
    }

    /// Validates and resolves the statistics plus the fixed initial errors.
    pub fn params(&self) -> Result<ImuErrorParams, ConfigError> {
        let key = |k: &str| format!("imu.{k}");
        let stats = self.stats()?;
        let bias = |k: &str, v: Option<[f64; 3]>| -> Result<Option<Vector3<f64>>, ConfigError> {
            match v {
                Some(b) if b.iter().all(|x| x.is_finite()) => Ok(Some(Vector3::from(b))),
                Some(_) => Err(ConfigError::key(key(k), "must be finite")),
                None => Ok(None),
            }
        };
        let m = |k: &str, v: Option<[[f64; 3]; 3]>| -> Result<Option<Matrix3<f64>>, ConfigError> {
            let Some(rows) = v else { return Ok(None) };
            if !rows.iter().flatten().all(|x| x.is_finite()) {
                return Err(ConfigError::key(key(k), "must be finite"));
            }
            if rows[0][1] != 0.0 || rows[0][2] != 0.0 {
                return Err(ConfigError::key(
                    key(k),
                    "pivot-axis form (eq. 2) requires m12 = m13 = 0",
                ));
            }
            Ok(Some(Matrix3::from_fn(|i, j| rows[i][j])))
        };
        Ok(ImuErrorParams {
            stats,
            gyro_fixed: FixedErrors {
                bias: bias("gyro_bias_radps", self.gyro_bias_radps)?,
                m: m("gyro_m", self.gyro_m)?,
            },
            accel_fixed: FixedErrors {
                bias: bias("accel_bias_mps2", self.accel_bias_mps2)?,
                m: m("accel_m", self.accel_m)?,
            },
        })
    }
}

/// The true sensor errors (for evaluation against the filter's estimates).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuErrorState {
    pub gyro_bias_radps: Vector3<f64>,
    /// Pivot-axis form: `(0,1)` and `(0,2)` are always zero.
    pub gyro_m: Matrix3<f64>,
    pub accel_bias_mps2: Vector3<f64>,
    pub accel_m: Matrix3<f64>,
}

/// The free elements of the pivot-axis matrix: diagonal (scale) and misalignment.
const DIAG: [(usize, usize); 3] = [(0, 0), (1, 1), (2, 2)];
const OFF: [(usize, usize); 4] = [(1, 0), (1, 2), (2, 0), (2, 1)];

fn normal(rng: &mut NavRng) -> f64 {
    StandardNormal.sample(rng)
}

/// One sensor triad's errors and random streams.
#[derive(Debug, Clone)]
struct Triad {
    p: TriadStats,
    bias: Vector3<f64>,
    m: Matrix3<f64>,
    noise: NavRng,
    bias_walk: NavRng,
    scale_walk: NavRng,
    misalign_walk: NavRng,
}

impl Triad {
    fn new(p: &TriadStats, fixed: &FixedErrors, seed: u64, name: &str) -> Self {
        let s = |c: &str| rng::stream(seed, &format!("imu.{name}.{c}"), 0);
        let bias = match fixed.bias {
            Some(b) => b,
            None => {
                let mut r = s("bias");
                Vector3::from_fn(|_, _| p.bias_sigma * normal(&mut r))
            }
        };
        let m = match fixed.m {
            Some(m) => m,
            None => {
                let mut m = Matrix3::zeros();
                let mut rs = s("scale");
                for ij in DIAG {
                    m[ij] = p.scale_sigma * normal(&mut rs);
                }
                let mut rm = s("misalign");
                for ij in OFF {
                    m[ij] = p.misalign_sigma_rad * normal(&mut rm);
                }
                m
            }
        };
        Triad {
            p: *p,
            bias,
            m,
            noise: s("noise"),
            bias_walk: s("bias-walk"),
            scale_walk: s("scale-walk"),
            misalign_walk: s("misalign-walk"),
        }
    }

    /// Advances the Wiener processes by `dt_s`, then measures `x` over `dt_s`.
    #[inline]
    fn apply(&mut self, x: Vector3<f64>, dt_s: f64, nominal_dt_s: f64) -> Vector3<f64> {
        if !(dt_s > 0.0 && dt_s.is_finite()) {
            return x + self.m * x;
        }
        let sq = dt_s.sqrt();
        let p = &self.p;
        if p.bias_walk_per_sqrt_s > 0.0 {
            let q = p.bias_walk_per_sqrt_s * sq;
            for i in 0..3 {
                self.bias[i] += q * normal(&mut self.bias_walk);
            }
        }
        if p.scale_walk_per_sqrt_s > 0.0 {
            let q = p.scale_walk_per_sqrt_s * sq;
            for ij in DIAG {
                self.m[ij] += q * normal(&mut self.scale_walk);
            }
        }
        if p.misalign_walk_rad_per_sqrt_s > 0.0 {
            let q = p.misalign_walk_rad_per_sqrt_s * sq;
            for ij in OFF {
                self.m[ij] += q * normal(&mut self.misalign_walk);
            }
        }
        let mut y = x + self.m * x + self.bias * dt_s;
        if p.noise_sigma > 0.0 {
            // Per-sample sigma at this interval, at constant random walk.
            let s = p.noise_sigma * (nominal_dt_s / dt_s).sqrt() * dt_s;
            for i in 0..3 {
                y[i] += s * normal(&mut self.noise);
            }
        }
        y
    }
}

/// The IMU error model: true increments in, measured increments out.
#[derive(Debug, Clone)]
pub struct ImuErrorModel {
    gyro: Triad,
    accel: Triad,
    nominal_dt_s: f64,
    ideal: bool,
}

impl ImuErrorModel {
    /// Draws the initial errors from the seeded streams.
    pub fn new(params: &ImuErrorParams, seed: u64) -> Self {
        ImuErrorModel {
            gyro: Triad::new(&params.stats.gyro, &params.gyro_fixed, seed, "gyro"),
            accel: Triad::new(&params.stats.accel, &params.accel_fixed, seed, "accel"),
            nominal_dt_s: 1.0 / params.stats.rate_hz,
            ideal: stats_are_zero(&params.stats.gyro)
                && stats_are_zero(&params.stats.accel)
                && params.gyro_fixed.is_zero()
                && params.accel_fixed.is_zero(),
        }
    }

    /// Measures the true increments over an interval of `dt_s` seconds (body axes, rad and
    /// m/s): advances the Wiener processes by `dt_s`, then applies eq. (1) in increment form.
    /// No allocation. With an all-zero model the output is the input, bit for bit.
    #[inline]
    pub fn apply(
        &mut self,
        dtheta_true_body_rad: Vector3<f64>,
        dv_true_body_mps: Vector3<f64>,
        dt_s: f64,
    ) -> (Vector3<f64>, Vector3<f64>) {
        if self.ideal {
            return (dtheta_true_body_rad, dv_true_body_mps);
        }
        (
            self.gyro
                .apply(dtheta_true_body_rad, dt_s, self.nominal_dt_s),
            self.accel.apply(dv_true_body_mps, dt_s, self.nominal_dt_s),
        )
    }

    /// The current true errors: after `apply`, the ones that sample used.
    pub fn current(&self) -> ImuErrorState {
        ImuErrorState {
            gyro_bias_radps: self.gyro.bias,
            gyro_m: self.gyro.m,
            accel_bias_mps2: self.accel.bias,
            accel_m: self.accel.m,
        }
    }
}

/// Overlapping Allan deviation of a rate signal given as per-sample increments
/// (`increments[i]` = integral of the rate over sample `i`, each `sample_dt_s` long), at
/// `tau = m sample_dt_s`. With the phase `x_k = sum_{i<k} increments[i]` (N+1 points):
/// `sigma^2(tau) = sum_k (x_{k+2m} - 2 x_{k+m} + x_k)^2 / (2 tau^2 (N + 1 - 2m))`.
/// Returns NaN if there are fewer than `2m + 1` phase points or `m == 0`.
pub fn overlapping_adev(increments: &[f64], sample_dt_s: f64, m: usize) -> f64 {
    let n = increments.len() + 1;
    if m == 0 || n < 2 * m + 1 {
        return f64::NAN;
    }
    let mut x = Vec::with_capacity(n);
    let mut acc = 0.0;
    x.push(0.0);
    for d in increments {
        acc += d;
        x.push(acc);
    }
    let tau = m as f64 * sample_dt_s;
    let terms = n - 2 * m;
    let sum: f64 = (0..terms)
        .map(|k| {
            let d = x[k + 2 * m] - 2.0 * x[k + m] + x[k];
            d * d
        })
        .sum();
    (sum / (2.0 * tau * tau * terms as f64)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use navbox_trajectory::{TrajectoryConfig, TrajectoryKind, build, true_increments};
    use rand::Rng;

    const DT: f64 = 1e-3;

    fn grade_params(grade: ImuGrade, rate_hz: f64) -> ImuErrorParams {
        ImuErrorParams::from_stats(grade.stats(rate_hz).unwrap())
    }

    fn noise_only(grade: ImuGrade) -> ImuErrorParams {
        let mut p = grade_params(grade, 1000.0);
        for t in [&mut p.stats.gyro, &mut p.stats.accel] {
            *t = TriadStats {
                noise_sigma: t.noise_sigma,
                ..TriadStats::ZERO
            };
        }
        p
    }

    /// ADEV of a linear rate drift D is D tau / sqrt(2); of white rate noise sigma/sqrt(m).
    #[test]
    fn adev_on_synthetic_signals() {
        let d = 0.37;
        // Rate r(t) = D t: increment over sample i = D ((i+1)^2 - i^2) T^2 / 2.
        let inc: Vec<f64> = (0..10_000)
            .map(|i| d * ((i + 1) as f64 * (i + 1) as f64 - (i * i) as f64) * DT * DT / 2.0)
            .collect();
        for m in [1, 10, 100, 1000] {
            let tau = m as f64 * DT;
            let a = overlapping_adev(&inc, DT, m);
            assert!(
                (a / (d * tau / 2f64.sqrt()) - 1.0).abs() < 1e-9,
                "m {m}: {a}"
            );
        }
        // White rate noise, sigma 2, from an independent stream.
        let mut r = rng::stream(1, "test.adev", 0);
        let inc: Vec<f64> = (0..400_000).map(|_| 2.0 * normal(&mut r) * DT).collect();
        for m in [1, 10, 100] {
            let ratio = overlapping_adev(&inc, DT, m) / (2.0 / (m as f64).sqrt());
            assert!((ratio - 1.0).abs() < 0.03, "m {m}: {ratio}");
        }
        assert!(overlapping_adev(&inc[..10], DT, 6).is_nan());
        assert!(overlapping_adev(&inc, DT, 0).is_nan());
    }

    /// ADEV of the simulated noise (static trajectory, noise only, 600 s at 1 kHz, computed
    /// from the increments' errors, the three axes pooled) = sigma sqrt(T/tau).
    #[test]
    fn adev_of_simulated_noise() {
        let tr = build(&TrajectoryConfig::new(TrajectoryKind::Static)).unwrap();
        let (dth, dv) = true_increments(tr.as_ref(), 0.0, DT);
        for grade in [ImuGrade::Tactical, ImuGrade::Mems] {
            let p = noise_only(grade);
            let mut model = ImuErrorModel::new(&p, 42);
            let n = 600_000;
            let mut eg: Vec<Vec<f64>> = (0..3).map(|_| Vec::with_capacity(n)).collect();
            let mut ea: Vec<Vec<f64>> = (0..3).map(|_| Vec::with_capacity(n)).collect();
            for _ in 0..n {
                let (g, a) = model.apply(dth, dv, DT);
                for i in 0..3 {
                    eg[i].push(g[i] - dth[i]);
                    ea[i].push(a[i] - dv[i]);
                }
            }
            for (label, e, sigma) in [
                ("gyro", &eg, p.stats.gyro.noise_sigma),
                ("accel", &ea, p.stats.accel.noise_sigma),
            ] {
                for tau in [0.01, 0.1, 1.0] {
                    let m = (tau / DT).round() as usize;
                    let var: f64 = e
                        .iter()
                        .map(|x| overlapping_adev(x, DT, m).powi(2))
                        .sum::<f64>()
                        / 3.0;
                    let ratio = var.sqrt() / (sigma * (DT / tau).sqrt());
                    println!("{grade:?} {label}: ADEV({tau} s) / (sigma sqrt(T/tau)) = {ratio:.4}");
                    assert!(
                        (ratio - 1.0).abs() < 0.05,
                        "{grade:?} {label} tau {tau}: {ratio}"
                    );
                }
            }
        }
    }

    /// The initial draws over many seeds have the configured sigmas.
    #[test]
    fn drawn_parameters_have_the_configured_sigma() {
        for grade in [ImuGrade::Tactical, ImuGrade::Mems] {
            let p = grade_params(grade, 1000.0);
            let seeds = 2000u64;
            let mut acc = [[0.0f64; 3]; 2]; // [gyro, accel] x [bias, scale, misalign] sums of squares
            let mut cnt = [0.0f64; 3];
            for seed in 0..seeds {
                let s = ImuErrorModel::new(&p, seed).current();
                for (k, (b, m)) in [
                    (s.gyro_bias_radps, s.gyro_m),
                    (s.accel_bias_mps2, s.accel_m),
                ]
                .into_iter()
                .enumerate()
                {
                    acc[k][0] += b.norm_squared();
                    acc[k][1] += DIAG.iter().map(|&ij| m[ij] * m[ij]).sum::<f64>();
                    acc[k][2] += OFF.iter().map(|&ij| m[ij] * m[ij]).sum::<f64>();
                }
                cnt[0] += 3.0;
                cnt[1] += 3.0;
                cnt[2] += 4.0;
            }
            for (k, t) in [p.stats.gyro, p.stats.accel].iter().enumerate() {
                for (j, sigma) in [t.bias_sigma, t.scale_sigma, t.misalign_sigma_rad]
                    .into_iter()
                    .enumerate()
                {
                    let ratio = (acc[k][j] / cnt[j]).sqrt() / sigma;
                    println!(
                        "{grade:?} triad {k} component {j}: sample sigma / sigma = {ratio:.4}"
                    );
                    // 3-sigma sampling error of a std estimate from >= 6000 draws: 2.7 %.
                    assert!((ratio - 1.0).abs() < 0.04, "{grade:?} {k} {j}: {ratio}");
                }
            }
        }
    }

    /// The simulator's tactical IMU is the table's Table 1 entry, and its noise at another
    /// rate keeps the random walk.
    #[test]
    fn tactical_values_are_table_1() {
        let p = ImuModelConfig::new(ImuGrade::Tactical).params().unwrap();
        assert_eq!(p.stats, ImuGrade::Tactical.stats(1000.0).unwrap());
        assert!((p.stats.gyro.bias_sigma - 4.848_136_811e-7).abs() < 1e-15);
        assert!((p.stats.accel.bias_sigma - 9.806_65e-4).abs() < 1e-15);
        assert_eq!(
            (p.stats.gyro.noise_sigma, p.stats.accel.noise_sigma),
            (1.8e-7, 1.72e-5)
        );
        let mut c = ImuModelConfig::new(ImuGrade::Tactical);
        c.rate_hz = 250.0;
        let p2 = c.params().unwrap();
        assert!(
            (p2.stats.gyro.noise_sigma * (1.0f64 / 250.0).sqrt() - 1.8e-7 * 1e-3f64.sqrt()).abs()
                < 1e-20
        );
    }

    /// The Wiener processes grow with the configured intensity and never touch m12, m13.
    #[test]
    fn random_walk_intensity_and_pivot_structure() {
        let q = 1e-3;
        let mut c = ImuModelConfig::new(ImuGrade::Ideal);
        c.gyro_bias_walk_radps_per_sqrt_s = Some(q);
        c.gyro_scale_walk_per_sqrt_s = Some(q);
        c.gyro_misalign_walk_rad_per_sqrt_s = Some(q);
        c.accel_misalign_walk_rad_per_sqrt_s = Some(q);
        c.accel_scale_walk_per_sqrt_s = Some(q);
        let p = c.params().unwrap();
        let (mut sb, mut sm) = (0.0, 0.0);
        let seeds = 400;
        let x = Vector3::new(0.01, 0.02, -0.03);
        for seed in 0..seeds {
            let mut m = ImuErrorModel::new(&p, seed);
            for _ in 0..1000 {
                m.apply(x, x, DT);
                let s = m.current();
                for mm in [s.gyro_m, s.accel_m] {
                    assert!(mm[(0, 1)] == 0.0 && mm[(0, 2)] == 0.0);
                }
            }
            let s = m.current();
            sb += s.gyro_bias_radps.norm_squared() / 3.0;
            sm += s.accel_m[(2, 1)].powi(2);
        }
        // After 1 s the std is q.
        let rb = (sb / seeds as f64).sqrt() / q;
        let rm = (sm / seeds as f64).sqrt() / q;
        println!("walk after 1 s: bias std / q = {rb:.3}, m32 std / q = {rm:.3}");
        assert!(
            (rb - 1.0).abs() < 0.1 && (rm - 1.0).abs() < 0.2,
            "{rb} {rm}"
        );
    }

    #[test]
    fn ideal_is_bit_exact_and_models_are_deterministic() {
        let tr = build(&TrajectoryConfig::new(TrajectoryKind::PaperHd)).unwrap();
        let ideal = ImuModelConfig::new(ImuGrade::Ideal).params().unwrap();
        let mut mi = ImuErrorModel::new(&ideal, 5);
        let p = ImuModelConfig::new(ImuGrade::Tactical).params().unwrap();
        let (mut a, mut b, mut c) = (
            ImuErrorModel::new(&p, 9),
            ImuErrorModel::new(&p, 9),
            ImuErrorModel::new(&p, 10),
        );
        let mut r = rng::stream(3, "test.dt", 0);
        let mut t = 0.0;
        let mut differs = false;
        for k in 0..2000 {
            let dt = if k % 7 == 3 {
                r.random_range(0.5e-3..2e-3)
            } else {
                DT
            };
            let (dth, dv) = true_increments(tr.as_ref(), t, t + dt);
            t += dt;
            let out = mi.apply(dth, dv, dt);
            assert_eq!(out.0.map(f64::to_bits), dth.map(f64::to_bits));
            assert_eq!(out.1.map(f64::to_bits), dv.map(f64::to_bits));
            let (oa, ob, oc) = (
                a.apply(dth, dv, dt),
                b.apply(dth, dv, dt),
                c.apply(dth, dv, dt),
            );
            assert_eq!(oa, ob);
            differs |= oa != oc;
            assert_ne!(oa.0, dth);
        }
        assert!(differs);
        assert_eq!(a.current(), b.current());
        assert_eq!(mi.current().gyro_m, Matrix3::zeros());
    }

    /// One stream per component: removing the noise leaves the drawn errors identical.
    #[test]
    fn components_use_independent_streams() {
        let p = grade_params(ImuGrade::Mems, 1000.0);
        let mut q = p;
        q.stats.gyro.noise_sigma = 0.0;
        q.stats.accel.scale_sigma = 0.0;
        let (sp, sq) = (
            ImuErrorModel::new(&p, 77).current(),
            ImuErrorModel::new(&q, 77).current(),
        );
        assert_eq!(sp.gyro_bias_radps, sq.gyro_bias_radps);
        assert_eq!(sp.gyro_m, sq.gyro_m);
        assert_eq!(sp.accel_bias_mps2, sq.accel_bias_mps2);
        for ij in OFF {
            assert_eq!(sp.accel_m[ij], sq.accel_m[ij]);
        }
        for ij in DIAG {
            assert_eq!(sq.accel_m[ij], 0.0);
        }
    }

    #[test]
    fn fixed_values_apply_exactly() {
        let mut c = ImuModelConfig::new(ImuGrade::Ideal);
        c.gyro_bias_radps = Some([1e-5, 0.0, -2e-5]);
        c.accel_m = Some([[1e-3, 0.0, 0.0], [2e-3, 0.0, 0.0], [0.0, 0.0, -1e-3]]);
        let mut m = ImuErrorModel::new(&c.params().unwrap(), 1);
        let x = Vector3::new(0.1, 0.2, 0.3);
        let (g, a) = m.apply(x, x, 0.01);
        assert!((g - (x + Vector3::new(1e-7, 0.0, -2e-7))).norm() < 1e-18);
        assert!((a - Vector3::new(0.1001, 0.2002, 0.2997)).norm() < 1e-15);
    }

    #[test]
    fn config_parses_and_names_bad_keys() {
        let c: ImuModelConfig =
            toml::from_str("grade = \"mems\"\ngyro_noise_sigma_radps = 1e-3\n").unwrap();
        assert_eq!(c.grade, ImuGrade::Mems);
        assert_eq!(c.rate_hz, 1000.0);
        assert_eq!(c.params().unwrap().stats.gyro.noise_sigma, 1e-3);
        let e = toml::from_str::<ImuModelConfig>("grade = \"tactical\"\ngyro_bias = 1.0\n")
            .unwrap_err();
        assert!(e.to_string().contains("unknown field `gyro_bias`"), "{e}");
        let mut c = ImuModelConfig::new(ImuGrade::Tactical);
        c.accel_scale_sigma = Some(-1.0);
        assert_eq!(
            c.validate().unwrap_err().to_string(),
            "scenario: imu.accel_scale_sigma: must be finite and >= 0"
        );
        let mut c = ImuModelConfig::new(ImuGrade::Tactical);
        c.gyro_m = Some([[0.0, 1e-3, 0.0], [0.0; 3], [0.0; 3]]);
        assert_eq!(
            c.validate().unwrap_err().to_string(),
            "scenario: imu.gyro_m: pivot-axis form (eq. 2) requires m12 = m13 = 0"
        );
        for bad in [0.0, -1.0, f64::NAN, 1e9] {
            let mut c = ImuModelConfig::new(ImuGrade::Tactical);
            c.rate_hz = bad;
            assert_eq!(c.validate().unwrap_err().key, "imu.rate_hz", "{bad}");
        }
    }

    /// `custom` has no defaults: the first statistic not set is named; with all set, the
    /// values are exactly the ones given.
    #[test]
    fn custom_grade_needs_every_statistic() {
        let c: ImuModelConfig = toml::from_str("grade = \"custom\"\n").unwrap();
        let e = c.validate().unwrap_err();
        assert_eq!(e.key, "imu.gyro_bias_sigma_radps", "{e}");
        assert!(e.problem.contains("custom"), "{e}");
        let mut c = ImuModelConfig::new(ImuGrade::Custom);
        let t = ImuGrade::Mems.stats(1000.0).unwrap();
        c.gyro_bias_sigma_radps = Some(t.gyro.bias_sigma);
        c.gyro_scale_sigma = Some(t.gyro.scale_sigma);
        c.gyro_misalign_sigma_rad = Some(t.gyro.misalign_sigma_rad);
        c.gyro_noise_sigma_radps = Some(t.gyro.noise_sigma);
        c.gyro_bias_walk_radps_per_sqrt_s = Some(t.gyro.bias_walk_per_sqrt_s);
        c.gyro_scale_walk_per_sqrt_s = Some(t.gyro.scale_walk_per_sqrt_s);
        c.gyro_misalign_walk_rad_per_sqrt_s = Some(t.gyro.misalign_walk_rad_per_sqrt_s);
        c.accel_bias_sigma_mps2 = Some(t.accel.bias_sigma);
        c.accel_scale_sigma = Some(t.accel.scale_sigma);
        c.accel_misalign_sigma_rad = Some(t.accel.misalign_sigma_rad);
        c.accel_noise_sigma_mps2 = Some(t.accel.noise_sigma);
        c.accel_bias_walk_mps2_per_sqrt_s = Some(t.accel.bias_walk_per_sqrt_s);
        c.accel_scale_walk_per_sqrt_s = Some(t.accel.scale_walk_per_sqrt_s);
        let e = c.validate().unwrap_err();
        assert_eq!(e.key, "imu.accel_misalign_walk_rad_per_sqrt_s", "{e}");
        c.accel_misalign_walk_rad_per_sqrt_s = Some(t.accel.misalign_walk_rad_per_sqrt_s);
        assert_eq!(c.stats().unwrap(), t);
    }
}
