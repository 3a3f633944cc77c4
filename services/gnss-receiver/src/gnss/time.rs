//! GNSS time: GPS system time as a continuous count of seconds since the GPS epoch
//! (1980-01-06T00:00:00 GPS), with conversions to (week, time of week), calendar dates and
//! UTC via the GPS-UTC leap-second count.
//!
//! Representation: whole seconds (`i64`) plus a fraction in [0, 1) (`f64`), so sub-nanosecond
//! resolution is kept over the whole GPS era (a bare `f64` of ~1.4e9 s has a 0.2 us ulp).

use std::ops::{Add, Sub};

pub const SECONDS_PER_DAY: i64 = 86_400;
pub const SECONDS_PER_WEEK: i64 = 604_800;

/// Days from 1970-01-01 to the GPS epoch 1980-01-06.
const GPS_EPOCH_DAYS_FROM_UNIX: i64 = 3_657;

/// `(floor(x) as i64, x - floor(x))`, bit for bit, without `f64::floor`: on the baseline
/// x86-64 target (no SSE4.1 `roundsd`) that is a library call, and the phase and time
/// accumulators of the 1 ms loops normalise with it several times per channel-interval.
/// Below 2^52 the truncation toward zero is exact and one below it when it rounded up; the
/// `+ 0.0` turns the `-0.0` of `x = -0.0` into the `+0.0` that `x - floor(x)` gives. Larger
/// magnitudes, infinities and NaN take `f64::floor` itself.
#[inline]
pub fn floor_split(x: f64) -> (i64, f64) {
    const EXACT: f64 = 4_503_599_627_370_496.0; // 2^52
    if x.abs() < EXACT {
        let mut w = x as i64;
        let mut wf = w as f64;
        if wf > x {
            w -= 1;
            wf -= 1.0;
        }
        (w, (x - wf) + 0.0)
    } else {
        let w = x.floor();
        (w as i64, x - w)
    }
}

/// A GPS system time instant.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd)]
pub struct GpsTime {
    /// Whole seconds since the GPS epoch.
    sec: i64,
    /// Fraction of a second, in [0, 1).
    frac_s: f64,
}

impl GpsTime {
    /// From whole seconds and a (any-sized) fractional part, normalised.
    pub fn new(sec: i64, frac_s: f64) -> Self {
        let (whole, frac_s) = floor_split(frac_s);
        let mut t = GpsTime {
            sec: sec + whole,
            frac_s,
        };
        if t.frac_s >= 1.0 {
            // floor() rounding at the top edge.
            t.sec += 1;
            t.frac_s -= 1.0;
        }
        t
    }

    /// From GPS week (continuous, not modulo 1024) and time of week, s.
    pub fn from_week_tow(week: u32, tow_s: f64) -> Self {
        GpsTime::new(i64::from(week) * SECONDS_PER_WEEK, tow_s)
    }

    /// GPS week (continuous) and time of week in [0, 604800) s.
    pub fn week_tow(&self) -> (u32, f64) {
        let week = self.sec.div_euclid(SECONDS_PER_WEEK);
        let tow = self.sec.rem_euclid(SECONDS_PER_WEEK) as f64 + self.frac_s;
        (week.max(0) as u32, tow)
    }

    /// Whole seconds since the GPS epoch (the instant is `whole_s() + frac_s()`).
    pub fn whole_s(&self) -> i64 {
        self.sec
    }

    /// Fraction of a second, in [0, 1).
    pub fn frac_s(&self) -> f64 {
        self.frac_s
    }

    /// Time of week, s.
    pub fn tow_s(&self) -> f64 {
        self.week_tow().1
    }

    /// From a calendar date and time given in the GPS time scale.
    pub fn from_gps_calendar(
        year: i32,
        month: u32,
        day: u32,
        hour: u32,
        min: u32,
        sec: f64,
    ) -> Self {
        let days = days_from_civil(year, month, day) - GPS_EPOCH_DAYS_FROM_UNIX;
        GpsTime::new(
            days * SECONDS_PER_DAY + i64::from(hour) * 3600 + i64::from(min) * 60,
            sec,
        )
    }

    /// From a calendar date and time in UTC, with the GPS-UTC leap-second count `leap_s`
    /// (GPS = UTC + leap_s). Use [`gps_minus_utc_s`] when the file gives no count.
    pub fn from_utc_calendar(
        year: i32,
        month: u32,
        day: u32,
        hour: u32,
        min: u32,
        sec: f64,
        leap_s: i32,
    ) -> Self {
        GpsTime::from_gps_calendar(year, month, day, hour, min, sec).add_s(f64::from(leap_s))
    }

    /// Calendar date and time in the GPS time scale: (year, month, day, hour, min, sec).
    pub fn to_gps_calendar(&self) -> (i32, u32, u32, u32, u32, f64) {
        let days = self.sec.div_euclid(SECONDS_PER_DAY);
        let sod = self.sec.rem_euclid(SECONDS_PER_DAY);
        let (y, m, d) = civil_from_days(days + GPS_EPOCH_DAYS_FROM_UNIX);
        (
            y,
            m,
            d,
            (sod / 3600) as u32,
            ((sod % 3600) / 60) as u32,
            (sod % 60) as f64 + self.frac_s,
        )
    }

    /// This instant shifted by `dt_s` seconds.
    pub fn add_s(self, dt_s: f64) -> Self {
        GpsTime::new(self.sec, self.frac_s + dt_s)
    }

    /// `self - other`, s.
    pub fn diff_s(self, other: GpsTime) -> f64 {
        (self.sec - other.sec) as f64 + (self.frac_s - other.frac_s)
    }

    /// Seconds since the GPS epoch as one `f64` (0.2 us resolution: for display only).
    pub fn as_seconds_f64(&self) -> f64 {
        self.sec as f64 + self.frac_s
    }
}

impl Sub for GpsTime {
    type Output = f64;
    fn sub(self, rhs: GpsTime) -> f64 {
        self.diff_s(rhs)
    }
}

impl Add<f64> for GpsTime {
    type Output = GpsTime;
    fn add(self, rhs: f64) -> GpsTime {
        self.add_s(rhs)
    }
}

/// Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant's algorithm).
pub fn days_from_civil(year: i32, month: u32, day: u32) -> i64 {
    let y = i64::from(year) - i64::from(month <= 2);
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let m = i64::from(month);
    let doy = (153 * (if m > 2 { m - 3 } else { m + 9 }) + 2) / 5 + i64::from(day) - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// Inverse of [`days_from_civil`].
pub fn civil_from_days(z: i64) -> (i32, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    ((y + i64::from(m <= 2)) as i32, m, d)
}

/// GPS-UTC leap seconds: (UTC date the count took effect, count). IERS Bulletin C; the last
/// entry (2017-01-01, 18 s) is still current at the time of writing.
const LEAP_TABLE: [((i32, u32, u32), i32); 18] = [
    ((1981, 7, 1), 1),
    ((1982, 7, 1), 2),
    ((1983, 7, 1), 3),
    ((1985, 7, 1), 4),
    ((1988, 1, 1), 5),
    ((1990, 1, 1), 6),
    ((1991, 1, 1), 7),
    ((1992, 7, 1), 8),
    ((1993, 7, 1), 9),
    ((1994, 7, 1), 10),
    ((1996, 1, 1), 11),
    ((1997, 7, 1), 12),
    ((1999, 1, 1), 13),
    ((2006, 1, 1), 14),
    ((2009, 1, 1), 15),
    ((2012, 7, 1), 16),
    ((2015, 7, 1), 17),
    ((2017, 1, 1), 18),
];

/// GPS-UTC in whole seconds at a UTC calendar date (table of [`LEAP_TABLE`]); used when a
/// RINEX header carries no LEAP SECONDS line.
pub fn gps_minus_utc_s(year: i32, month: u32, day: u32) -> i32 {
    let d = days_from_civil(year, month, day);
    LEAP_TABLE
        .iter()
        .rev()
        .find(|((y, m, dd), _)| days_from_civil(*y, *m, *dd) <= d)
        .map_or(0, |(_, n)| *n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_split_is_floor_bit_for_bit() {
        let reference = |x: f64| {
            let w = x.floor();
            (w as i64, x - w)
        };
        let mut xs = vec![
            0.0,
            -0.0,
            1.0,
            -1.0,
            0.5,
            -0.5,
            -1e-300,
            1e-300,
            -f64::MIN_POSITIVE,
            -1e-17,
            1.0 - f64::EPSILON / 2.0,
            -(1.0 - f64::EPSILON / 2.0),
            4_503_599_627_370_495.5,
            -4_503_599_627_370_495.5,
            4_503_599_627_370_496.0,
            -4_503_599_627_370_497.0,
            9.3e18,
            -9.3e18,
            1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        // A deterministic spread over magnitudes and signs.
        let mut u: u64 = 0x9e37_79b9_7f4a_7c15;
        for _ in 0..20_000 {
            u ^= u << 13;
            u ^= u >> 7;
            u ^= u << 17;
            let m = (u >> 11) as f64 / (1u64 << 53) as f64;
            let e = ((u & 0x3f) as i32) - 20;
            let s = if u & 0x40 == 0 { 1.0 } else { -1.0 };
            xs.push(s * m * 2f64.powi(e));
        }
        for x in xs {
            let (w, f) = floor_split(x);
            let (rw, rf) = reference(x);
            assert_eq!(w, rw, "{x:e}");
            assert_eq!(f.to_bits(), rf.to_bits(), "{x:e}");
        }
        let (w, f) = floor_split(f64::NAN);
        assert_eq!(w, 0);
        assert!(f.is_nan());
    }

    #[test]
    fn known_week_numbers() {
        // 2012-10-31 00:00 GPS is Wednesday of week 1712: tow = 3 * 86400.
        let t = GpsTime::from_gps_calendar(2012, 10, 31, 0, 0, 0.0);
        assert_eq!(t.week_tow(), (1712, 259_200.0));
        // 2005-04-02 00:00 GPS: Saturday of week 1316.
        let t = GpsTime::from_gps_calendar(2005, 4, 2, 0, 0, 0.0);
        assert_eq!(t.week_tow(), (1316, 518_400.0));
        assert_eq!(
            GpsTime::from_week_tow(0, 0.0).to_gps_calendar(),
            (1980, 1, 6, 0, 0, 0.0)
        );
    }

    #[test]
    fn calendar_round_trip_and_arithmetic() {
        let t = GpsTime::from_gps_calendar(2016, 2, 29, 23, 59, 59.25);
        assert_eq!(t.to_gps_calendar(), (2016, 2, 29, 23, 59, 59.25));
        let u = t.add_s(0.75);
        assert_eq!(u.to_gps_calendar(), (2016, 3, 1, 0, 0, 0.0));
        assert_eq!(u - t, 0.75);
        let w = t.add_s(-1.0e-9);
        assert!(((t - w) - 1.0e-9).abs() < 1e-15);
        for z in [-1000i64, 0, 3657, 10_000, 20_000] {
            let (y, m, d) = civil_from_days(z);
            assert_eq!(days_from_civil(y, m, d), z);
        }
    }

    #[test]
    fn leap_seconds() {
        assert_eq!(gps_minus_utc_s(2012, 6, 30), 15);
        assert_eq!(gps_minus_utc_s(2012, 10, 31), 16);
        assert_eq!(gps_minus_utc_s(2005, 4, 2), 13);
        assert_eq!(gps_minus_utc_s(2020, 1, 1), 18);
        let utc = GpsTime::from_utc_calendar(2012, 10, 31, 0, 15, 0.0, 16);
        assert_eq!(utc.week_tow(), (1712, 259_200.0 + 900.0 + 16.0));
    }
}
