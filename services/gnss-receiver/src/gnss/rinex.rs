//! Shared RINEX plumbing: the error type (file, line, field) and fixed-column field readers.

use std::path::Path;
use thiserror::Error;

/// What went wrong in a RINEX file.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum RinexErrorKind {
    #[error("bad header: {0}")]
    BadHeader(String),
    #[error("unknown or unsupported RINEX version {0:?}")]
    UnknownVersion(String),
    #[error("truncated record: {0}")]
    TruncatedRecord(String),
    #[error("not a number: {0:?}")]
    NonNumeric(String),
    #[error("bad value: {0}")]
    BadValue(String),
    #[error("cannot read file: {0}")]
    Io(String),
}

/// A RINEX parse error naming the file, the 1-based line and the field (just the file when
/// the whole file is concerned).
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{}", self.describe())]
pub struct RinexError {
    pub file: String,
    /// 1-based line number (0 when the whole file is concerned, e.g. I/O).
    pub line: usize,
    pub field: String,
    pub kind: RinexErrorKind,
}

impl RinexError {
    fn describe(&self) -> String {
        if self.line == 0 {
            format!("{}: {}", self.file, self.kind)
        } else {
            format!(
                "{}:{}: field `{}`: {}",
                self.file, self.line, self.field, self.kind
            )
        }
    }
}

/// Reads a whole file as text for the parsers.
pub(crate) fn read_text(path: &Path) -> Result<String, RinexError> {
    // Only a regular file is opened: a directory, a FIFO or a device is refused by name.
    let bytes = navbox_common::fsutil::read_input(path).map_err(|e| RinexError {
        file: path.display().to_string(),
        line: 0,
        field: "file".into(),
        kind: RinexErrorKind::Io(e.source.to_string()),
    })?;
    // RINEX is ASCII; replace anything else so column slicing stays on char boundaries.
    Ok(bytes
        .iter()
        .map(|&b| if b.is_ascii() { b as char } else { '?' })
        .collect())
}

/// Error factory bound to one file.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Src<'a> {
    pub file: &'a str,
}

impl Src<'_> {
    pub fn err(&self, line: usize, field: &str, kind: RinexErrorKind) -> RinexError {
        RinexError {
            file: self.file.to_string(),
            line,
            field: field.to_string(),
            kind,
        }
    }

    /// Columns `[start, end)` (0-based) of `text`, blank-padded when the line is short.
    pub fn cols(text: &str, start: usize, end: usize) -> &str {
        let end = end.min(text.len());
        if start >= end { "" } else { &text[start..end] }
    }

    /// A floating-point field (Fortran `D` exponents accepted); `None` when blank.
    pub fn opt_f64(
        &self,
        text: &str,
        line: usize,
        start: usize,
        end: usize,
        field: &str,
    ) -> Result<Option<f64>, RinexError> {
        let s = Self::cols(text, start, end).trim();
        if s.is_empty() {
            return Ok(None);
        }
        let v: f64 = s
            .replace(['D', 'd'], "E")
            .parse()
            .map_err(|_| self.err(line, field, RinexErrorKind::NonNumeric(s.to_string())))?;
        if !v.is_finite() {
            return Err(self.err(line, field, RinexErrorKind::NonNumeric(s.to_string())));
        }
        Ok(Some(v))
    }

    /// A required floating-point field.
    pub fn f64(
        &self,
        text: &str,
        line: usize,
        start: usize,
        end: usize,
        field: &str,
    ) -> Result<f64, RinexError> {
        self.opt_f64(text, line, start, end, field)?.ok_or_else(|| {
            self.err(
                line,
                field,
                RinexErrorKind::BadValue(format!("blank (columns {}-{})", start + 1, end)),
            )
        })
    }

    /// An integer field; `None` when blank.
    pub fn opt_i64(
        &self,
        text: &str,
        line: usize,
        start: usize,
        end: usize,
        field: &str,
    ) -> Result<Option<i64>, RinexError> {
        let s = Self::cols(text, start, end).trim();
        if s.is_empty() {
            return Ok(None);
        }
        s.parse()
            .map(Some)
            .map_err(|_| self.err(line, field, RinexErrorKind::NonNumeric(s.to_string())))
    }

    /// A required integer field.
    pub fn i64(
        &self,
        text: &str,
        line: usize,
        start: usize,
        end: usize,
        field: &str,
    ) -> Result<i64, RinexError> {
        self.opt_i64(text, line, start, end, field)?.ok_or_else(|| {
            self.err(
                line,
                field,
                RinexErrorKind::BadValue(format!("blank (columns {}-{})", start + 1, end)),
            )
        })
    }
}

/// A header line's label (columns 61-80), trimmed.
pub(crate) fn header_label(text: &str) -> &str {
    Src::cols(text, 60, 80).trim()
}

/// The checks every RINEX reader makes first: line 1 is `RINEX VERSION / TYPE` with a version
/// 2.xx or 3.xx, and the header ends with `END OF HEADER`. Returns the version, the file-type
/// letter (column 21) and the index of the `END OF HEADER` line: header records are lines
/// `1..end`, the body starts at `end + 1`.
pub(crate) fn rinex_header(
    src: &Src<'_>,
    lines: &[&str],
) -> Result<(f64, char, usize), RinexError> {
    let label = "RINEX VERSION / TYPE";
    let first = lines
        .first()
        .ok_or_else(|| src.err(1, label, RinexErrorKind::BadHeader("empty file".into())))?;
    if header_label(first) != label {
        return Err(src.err(
            1,
            label,
            RinexErrorKind::BadHeader(format!(
                "first line must be {label}, found label {:?}",
                header_label(first)
            )),
        ));
    }
    let version = src.f64(first, 1, 0, 9, "RINEX VERSION / TYPE: version")?;
    if !(2..=3).contains(&(version.floor() as i64)) {
        return Err(src.err(
            1,
            "RINEX VERSION / TYPE: version",
            RinexErrorKind::UnknownVersion(Src::cols(first, 0, 9).trim().to_string()),
        ));
    }
    let file_type = Src::cols(first, 20, 21).chars().next().unwrap_or(' ');
    let end = lines
        .iter()
        .position(|l| header_label(l) == "END OF HEADER")
        .ok_or_else(|| {
            src.err(
                lines.len(),
                "END OF HEADER",
                RinexErrorKind::BadHeader("no END OF HEADER line".into()),
            )
        })?;
    Ok((version, file_type, end))
}

/// Two-digit RINEX 2 year to four digits (80-99 -> 19xx, 00-79 -> 20xx).
pub(crate) fn full_year(yy: i64) -> i32 {
    if yy >= 100 {
        yy as i32
    } else if yy >= 80 {
        1900 + yy as i32
    } else {
        2000 + yy as i32
    }
}

/// Checks a calendar epoch's ranges.
pub(crate) fn check_epoch(
    src: &Src<'_>,
    line: usize,
    field: &str,
    (mo, d, h, mi, s): (i64, i64, i64, i64, f64),
) -> Result<(), RinexError> {
    if !(1..=12).contains(&mo)
        || !(1..=31).contains(&d)
        || !(0..=23).contains(&h)
        || !(0..=59).contains(&mi)
        || !(0.0..61.0).contains(&s)
    {
        return Err(src.err(
            line,
            field,
            RinexErrorKind::BadValue(format!("epoch out of range: {mo}-{d} {h}:{mi}:{s}")),
        ));
    }
    Ok(())
}
