//! The tracking-loop layer of the correlator-level receiver (issue 9): pure kernels and the
//! per-channel state machine, in gnss-sdr's layering. Plain Rust: no transport, no I/O, no
//! clocks, no allocation per interval (every buffer is sized at construction), random numbers
//! only from `navbox_common::rng::stream`, floating point in a fixed order. Numbers and
//! expected figures: `shared/reference/tracking-oracle.md` ("the oracle"), Kaplan & Hegarty,
//! *Understanding GPS*, 2nd ed. ch. 5.
//!
//! | module | what |
//! |---|---|
//! | [`correlator`] | E/P/L/noise I/Q per interval from the true errors; BPSK triangle, sinc, noise correlated by R through a Cholesky factor; data bits and overlay codes; (C/N0)_eff under jamming |
//! | [`jitter`] | the loops' thermal jitter formulas (code, carrier) and the 3rd-order loop's natural frequency |
//! | [`discriminators`] | PLL (atan2, normalised atan2, Costas, amplitude-normalised coherent Q/A), FLL (cross/dot), DLL (coherent, noncoherent EMLP) |
//! | [`loop_filter`] | state-space 3rd/2nd-order PLL with FLL assist, 1st/2nd-order DLL; the discrete loop's real noise bandwidth and the BnT design correction |
//! | [`nco`] | carrier and carrier-aided code NCOs on integer + fraction phases |
//! | [`lock_detector`] | cos 2phi, C/N0 (NWPR, M2M4, SNV, coherent noise-referenced), code lock, fail counters |
//! | [`sync`] | overlay-code sync (NH10 / NH20, resolves the half cycle) and bit sync |
//! | [`acquisition`] | search time / cost / detection model for acquisition and reacquisition |
//! | [`channel`] | one channel: state machine, INS aiding feed-forward, observables, typed events |
//! | [`clock_estimator`] | the receiver clock estimated once for all channels: a Kalman filter of the oscillator's model on the aided channels' combined discriminators, outlier and jump screening |
//! | [`config`] | the channel's serde configuration (`[gnss.tracking.*]` of the scenario) |
//! | [`bank`] | the channel bank: one channel per selected satellite on the signal environment, the aiding's extrapolation and LOS projection (troposphere included), the common clock loop, observables for the PVT / RINEX / NMEA (their wire form is the crate's `wire` module, at the service boundary) |
//! | [`signal_meter`] | the channel's amplitude, C/N0 and noise floor, referred to the thermal floor through the front end's known gain (the normalised discriminators' `A_hat`) |
//! | [`truth`] | simulation truth for experiments: true cycle slips on 200 ms means (the oracle's criterion) |
//!
//! ## Conventions
//! - SI inside; phases in cycles (carrier) and chips (code), frequencies in Hz; every error
//!   is true minus replica.
//! - **Carrier phase** is the phase of the received carrier relative to the receiver's
//!   nominal-frequency replica, including the common receiver-oscillator phase: its rate is
//!   the carrier Doppler, `-(rdot + c ddt_rx) / lambda` (positive approaching). RINEX `L` is
//!   its negative. **Code phase** is the received code's transmit time times Rc, unwrapped:
//!   its rate is `Rc (1 + Doppler / f_c)`, and `pseudorange = c (t_rx - code_phase / Rc)`.
//! - One interval = one integrate-and-dump of `integration_s` (1 ms), taken aligned with the
//!   replica's code period (one symbol per interval); the caller's grid of epoch boundaries
//!   stands for those dumps, their ppm deviation from 1 ms neglected.
//!
//! ## Model and simplifications
//! - Correlator outputs are drawn from their distribution given the true errors (the
//!   oracle's formula), not computed from samples: no front-end filtering (the triangle is
//!   ideal, so is its noise correlation), no multipath, no quantisation, no cross-correlation
//!   between satellites, no code-Doppler smearing within an interval, carrier error linear
//!   over the interval. The noise correlator is independent of E/P/L.
//! - Acquisition is a cost and detection model ([`acquisition`]), evaluated against the truth
//!   at the end of each pass.
//! - The code-period count after a whole-code search is taken from the truth (the
//!   navigation message's time tag is not modelled); overlay sync is real and cross-checks
//!   it. The Costas half cycle of L1 C/A stays ambiguous (flagged).
//!
//! ## Choices
//! - **PLL discriminator:** amplitude-normalised coherent `Q / A_hat` on pilots (default),
//!   Costas on data. atan2's gain collapses as `sqrt(pi C/N0 T)` at low SNR (0.46 at
//!   20 dB-Hz, 0.31 at 16, 0.17 at 10: the exact `1 - e^-rho + sqrt(pi rho) erfc(sqrt(rho))`)
//!   below the 0.379 a 3rd-order loop needs; even normalised its noise is ~2.1x the linear
//!   discriminator's below ~1 per-epoch SNR. `Q / A_hat` keeps unit gain and the linear noise
//!   `1/(2 C/N0 T)`; the oracle's Monte Carlo credits it with ~3 dB of J/S in both regimes.
//!   `A_hat` is the magnitude of an exponential average of the wiped prompt (time constant
//!   0.1 s unaided, 1 s aided; below).
//! - **Clock in aided mode (trap 1):** a receiver-clock drift enters the aided NCO's
//!   feed-forward with the LOS range rate; the loop tracks only its estimation error at
//!   1 Hz. The bank's common clock loop provides it ([`bank`]: 5 Hz on the aided channels'
//!   mean discriminator). Without a valid drift the aided loop runs at 3 Hz and tracks the
//!   oscillator itself.
//! - **Switching (trap 5):** 3rd order kept, states re-expressed as residuals of the
//!   feed-forward; on engaging, the residual frequency is averaged over 0.5 s of valid aiding
//!   and the residual rate starts at zero (the 42 Hz loop's rate state would cost ~100 deg at
//!   1 Hz); on dropping, the last feed-forward is added back. Bandwidth changes touch only
//!   gains. Kaplan's 3rd-order loop is lightly damped (roots -2.10 and -0.149 +- 0.673j
//!   times omega0): a 1 Hz loop works off what it inherits with a 5.3 s time constant.
//! - **Amplitude for `Q / A_hat`:** `|mean P|` of the wiped prompt (phase-insensitive, noise
//!   bias removed), not `mean I` (which follows a slow phase error and makes `Q / A_hat` a
//!   `tan`). Under fast jitter it reads `A exp(-sigma^2/2)`, so the thermal variance is
//!   `sigma_lin^2 exp(sigma_lin^2)`: +4.6 % at 12 deg (measured +1.5 % beyond it at 42 Hz /
//!   30 dB-Hz); at most +17 % at the aided regime's 23 deg, less as its 1 Hz jitter is slow
//!   against the 1 s average.
//! - **DLL:** 2nd order, carrier-aided, coherent `(I_E - I_L) / (2 A_hat)` on synchronised
//!   pilots (trap 6), 0.1 Hz tracking; data signals (or `dll.discriminator_pilot =
//!   "noncoherent-emlp"`) use early-minus-late power normalised by the estimated prompt
//!   power, which keeps unit gain and the oracle's squaring loss (the self-normalised form's
//!   gain is 0.44 at 35 dB-Hz). Pull-in: 2 Hz on the self-normalised envelope (no amplitude
//!   needed); the rate state is cleared at the end of pull-in.
//! - **NCO precision:** `i64` whole cycles/chips + `f64` fraction: full resolution for any run
//!   length.
//! - **Bandwidths** are Kaplan design values as in the paper (42 Hz designed = 45.5 Hz
//!   effective at 1 ms); `pll.correct_discrete_bandwidth` designs for the effective value.
//!
//! ## Not done (yet)
//! - `A_hat` follows a J/S step with the mode's time constant: a jammer stepping by tens of
//!   dB within ~1 s leaves the aided loop's gain `A / A_hat` below Kaplan's stability bound
//!   (0.379) for seconds. Ramps are fine (the Monte Carlo ramps at 2 dB/s). A fast
//!   power-based bound on `A_hat` would fix it.
//! - No coasting: with the signal gone the loop free-runs on its noise until the lock
//!   detectors declare the loss (unaided ~0.2 s, aided 3..5 s).
//! - Pull-in is always unaided (no aided reacquisition pull-in); the 2nd-order FLL assist
//!   runs only in pull-in.
//! - Data signals: the half cycle is not resolved (no navigation message), NWPR is not used
//!   on them (M2M4 instead), and their aided regime is not tuned.
//! - Model limits listed above (ideal front end, no multipath, acquisition as a model).
//!
//! ## Long Monte Carlo
//! `channel_tests::lock_threshold_monte_carlo` (`#[ignore]`, ~10 s in release) measures the
//! loops' lock limit the oracle's way (first slip on 200 ms means, 16 seeds x 60 s, 50 g
//! sinusoid, lock detectors opened) and prints, per discriminator, the C/N0 where half the
//! runs hold and its J/S (45 dB-Hz, Q = 2):
//! `cargo test --release -p gnss-receiver --lib lock_threshold_monte_carlo -- --ignored --nocapture`.
//! Measured (seed base 0): unaided 42 Hz `Q / A_hat` 24.3 dB-Hz = 48.7 dB (oracle MC 24.5 /
//! 48.6), normalised atan2 45.5 dB (oracle 45.75), raw atan2 46.3 dB; aided 1 Hz with exact
//! aiding `Q / A_hat` 7.3 dB-Hz = 65.8 dB (oracle 65.1..67.7), normalised atan2 62.9 dB, raw
//! atan2 never holds (trap 4). Gain 17.1 dB (paper 17).
//!
//! The closed-loop tests run fixed seeds; `NAVBOX_TRACKING_SEED_BASE=N` moves them to
//! another seed set (a sweep over bases checks that no property rests on lucky seeds).

#![warn(missing_docs)]

pub mod acquisition;
pub mod bank;
pub mod channel;
pub mod clock_estimator;
pub mod config;
pub mod correlator;
pub mod discriminators;
pub mod jitter;
pub mod lock_detector;
pub mod loop_filter;
pub mod nco;
pub mod signal_meter;
pub mod sync;
pub mod truth;

#[cfg(test)]
mod channel_tests;
#[cfg(test)]
mod clock_tests;
#[cfg(test)]
mod harness;

pub use channel::{
    AidingInput, AidingStatus, Channel, ChannelError, ChannelEvent, ChannelOutput, ChannelState,
    EpochInput, HotStart, LossReason, TruthDiagnostics,
};
pub use config::ChannelConfig;
pub use nco::LongPhase;
