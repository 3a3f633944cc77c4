//! `navbox export`: recordings (postcard) back to CSV, one file per recording, its columns
//! those of the message's description in the protocol crate (`navbox_protocol::describe`:
//! names carrying frame and unit as on the wire, vectors flattened to
//! `<name>_<axis>_<unit>`); or all of a run's recordings to one MCAP file ([`export_mcap`]:
//! JSON messages with a JSON Schema per type, the same columns) that Foxglove and
//! PlotJuggler open.

use navbox_common::fsutil::{AtomicFile, FileError};
use navbox_protocol::describe::{
    Describe, DescribeRows, Kind, Value as DValue, column_names, columns, values_into,
};
use navbox_protocol::{
    Aiding, ChannelStatus, GnssObservables, GnssPvt, Health, ImuSample, Message, NavSolution,
    Progress, TrackingEvent,
};
use navbox_runtime::record::{RecordError, read_recording, recording_type};
use navbox_system::say;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Why an export failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error(transparent)]
    File(#[from] FileError),
    #[error("{path}: {source}")]
    Csv { path: PathBuf, source: csv::Error },
    #[error("{0}: no such directory (expected a run's output directory or its rec/ directory)")]
    NoInput(PathBuf),
    #[error("{0}: holds no recording (*.nbrec)")]
    Empty(PathBuf),
    #[error("{path}: MCAP: {detail}")]
    Mcap { path: PathBuf, detail: String },
    #[error("{path}: JSON: {source}")]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
}

/// What `navbox export` writes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum ExportFormat {
    /// One CSV file per recording (`<in>/csv/<recording>.csv`).
    #[default]
    Csv,
    /// One MCAP file for the run (`<in>/run.mcap`), JSON messages with JSON schemas.
    Mcap,
}

/// Write the CSV of the messages of `src` to `dst`: the columns of the message's description
/// (`navbox_protocol::describe`), a header row and one row per message, or per record of a
/// message with records ([`Exported::csv_rows`]); none at all for an empty recording.
/// Returns the rows written.
fn write_csv<T: Exported>(src: &Path, dst: &Path) -> Result<usize, ExportError> {
    let msgs: Vec<T> = read_recording(src)?;
    let csv_err = |source| ExportError::Csv {
        path: dst.to_path_buf(),
        source,
    };
    let mut file = AtomicFile::create(dst)?;
    let mut rows = 0;
    {
        let mut w = csv::WriterBuilder::new()
            .has_headers(false)
            .from_writer(file.writer());
        if !msgs.is_empty() {
            w.write_record(T::csv_columns()).map_err(csv_err)?;
        }
        let mut row = Vec::new();
        for m in &msgs {
            let mut res = Ok(());
            m.csv_rows(&mut row, &mut |r| {
                if res.is_ok() {
                    rows += 1;
                    res = w.serialize(r);
                }
            });
            res.map_err(csv_err)?;
        }
        w.flush().map_err(|e| csv_err(e.into()))?;
    }
    file.commit()?;
    Ok(rows)
}

/// How a message type is exported: by default its description's flat view, one CSV row and
/// one flat JSON object per message; a message with a list of records
/// ([`DescribeRows`]: `GnssObservables`) one CSV row per record, and a JSON object with the
/// records as an array of objects.
trait Exported: Message + Describe {
    /// The CSV header.
    fn csv_columns() -> Vec<String> {
        column_names::<Self>()
    }
    /// Each CSV row of `self` to `out` (`buf`: scratch).
    fn csv_rows(&self, buf: &mut Vec<DValue>, out: &mut dyn FnMut(&[DValue])) {
        buf.clear();
        values_into(self, buf);
        out(buf);
    }
    /// The MCAP message's JSON Schema.
    fn schema() -> serde_json::Value {
        json_schema_of(&columns::<Self>(), Self::TYPE_NAME)
    }
    /// The MCAP message (`columns`: [`column_names`]).
    fn json(&self, columns: &[String]) -> Result<Vec<u8>, serde_json::Error> {
        json_of(self, columns)
    }
}

impl Exported for ImuSample {}
impl Exported for GnssPvt {}
impl Exported for Aiding {}
impl Exported for NavSolution {}
impl Exported for Health {}
impl Exported for Progress {}
impl Exported for ChannelStatus {}
impl Exported for TrackingEvent {}

/// Where the records go in a [`DescribeRows`] message's JSON.
const ROWS_KEY: &str = "sats";

impl Exported for GnssObservables {
    fn csv_columns() -> Vec<String> {
        let mut c = column_names::<Self>();
        c.extend(column_names::<<Self as DescribeRows>::Row>());
        c
    }
    /// One row per satellite (none for an epoch without one).
    fn csv_rows(&self, buf: &mut Vec<DValue>, out: &mut dyn FnMut(&[DValue])) {
        let mut epoch = Vec::new();
        values_into(self, &mut epoch);
        for r in self.rows() {
            buf.clear();
            buf.extend_from_slice(&epoch);
            values_into(r, buf);
            out(buf);
        }
    }
    fn schema() -> serde_json::Value {
        let mut s = json_schema_of(&columns::<Self>(), Self::TYPE_NAME);
        let row = json_schema_of(
            &columns::<<Self as DescribeRows>::Row>(),
            "navbox.SatObservation.v1",
        );
        s["properties"][ROWS_KEY] = serde_json::json!({
            "type": "array",
            "items": { "type": "object", "properties": row["properties"], "required": row["required"] },
        });
        if let Some(r) = s["required"].as_array_mut() {
            r.push(ROWS_KEY.into());
        }
        s
    }
    fn json(&self, columns: &[String]) -> Result<Vec<u8>, serde_json::Error> {
        let mut values = Vec::with_capacity(columns.len());
        values_into(self, &mut values);
        let row_cols = column_names::<<Self as DescribeRows>::Row>();
        let rows: Vec<Vec<DValue>> = self
            .rows()
            .iter()
            .map(|r| {
                let mut v = Vec::with_capacity(row_cols.len());
                values_into(r, &mut v);
                v
            })
            .collect();
        serde_json::to_vec(&JsonRows {
            row: JsonRow {
                columns,
                values: &values,
            },
            rows: rows
                .iter()
                .map(|v| JsonRow {
                    columns: &row_cols,
                    values: v,
                })
                .collect(),
        })
    }
}

/// A [`DescribeRows`] message as JSON: its columns, then its records under [`ROWS_KEY`].
struct JsonRows<'a> {
    row: JsonRow<'a>,
    rows: Vec<JsonRow<'a>>,
}

impl Serialize for JsonRows<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut m = s.serialize_map(Some(self.row.columns.len() + 1))?;
        for (c, v) in self.row.columns.iter().zip(self.row.values) {
            m.serialize_entry(c, v)?;
        }
        m.serialize_entry(ROWS_KEY, &self.rows)?;
        m.end()
    }
}

/// The columns of every exported message type as a Markdown table (one row per field: its
/// columns, unit, frame and codes), from the descriptions: the table of `docs/outputs.md`
/// ("CSV and MCAP columns"), which a test checks against this.
pub fn columns_reference() -> String {
    fn rows<T: Describe>(label: &str, out: &mut String) {
        use navbox_protocol::describe::{Frame, Layout};
        for f in T::FIELDS {
            if matches!(f.layout, Layout::Reserved | Layout::Header | Layout::Rows) {
                continue;
            }
            let cols: Vec<String> = f.columns().into_iter().map(|c| c.name).collect();
            let codes = f.codes.map_or(String::new(), |t| {
                t.codes
                    .iter()
                    .map(|(c, n)| format!("{c} `{n}`"))
                    .collect::<Vec<_>>()
                    .join(", ")
            });
            let frame = match f.frame {
                Frame::None => "",
                other => other.token(),
            };
            let codes = match (codes.is_empty(), f.note.is_empty()) {
                (_, true) => codes,
                (true, false) => f.note.to_string(),
                (false, false) => format!("{codes}; {}", f.note),
            };
            out.push_str(&format!(
                "| {label} | `{}` | {} | {frame} | {codes} |\n",
                cols.join(", "),
                f.unit
            ));
        }
    }
    fn message<T: Message + Describe>(out: &mut String) {
        rows::<T>(&format!("`{}`", T::TYPE_NAME), out);
    }
    let mut out =
        String::from("| message | columns | unit | frame | codes |\n|---|---|---|---|---|\n");
    rows::<navbox_protocol::Header>("every message, first: the header", &mut out);
    message::<ImuSample>(&mut out);
    message::<GnssPvt>(&mut out);
    message::<Aiding>(&mut out);
    message::<NavSolution>(&mut out);
    message::<Health>(&mut out);
    message::<ChannelStatus>(&mut out);
    message::<TrackingEvent>(&mut out);
    message::<Progress>(&mut out);
    message::<GnssObservables>(&mut out);
    rows::<navbox_protocol::SatObservation>("`navbox.GnssObservables.v1`, per satellite", &mut out);
    // The codes of TrackingEvent's `reason`, which its kind selects.
    out.push('\n');
    for (name, t) in [
        ("loss_reason", &navbox_protocol::loss_reason::TABLE),
        (
            "aiding_drop_reason",
            &navbox_protocol::aiding_drop_reason::TABLE,
        ),
    ] {
        let codes: Vec<String> = t.codes.iter().map(|(c, n)| format!("{c} `{n}`")).collect();
        out.push_str(&format!("`{name}`: {}.\n", codes.join(", ")));
    }
    out
}

/// Call `f::<T>(args)` with `T` the message type recorded in `src` (a navbox recording), or
/// return the error naming the file and the type it holds.
macro_rules! by_type {
    ($src:expr, $f:ident($($arg:expr),*)) => {{
        let ty = recording_type(&$src)?;
        match ty.as_str() {
            t if t == ImuSample::TYPE_NAME => $f::<ImuSample>($($arg),*)?,
            t if t == GnssPvt::TYPE_NAME => $f::<GnssPvt>($($arg),*)?,
            t if t == Aiding::TYPE_NAME => $f::<Aiding>($($arg),*)?,
            t if t == NavSolution::TYPE_NAME => $f::<NavSolution>($($arg),*)?,
            t if t == Health::TYPE_NAME => $f::<Health>($($arg),*)?,
            t if t == Progress::TYPE_NAME => $f::<Progress>($($arg),*)?,
            t if t == ChannelStatus::TYPE_NAME => $f::<ChannelStatus>($($arg),*)?,
            t if t == TrackingEvent::TYPE_NAME => $f::<TrackingEvent>($($arg),*)?,
            t if t == GnssObservables::TYPE_NAME => $f::<GnssObservables>($($arg),*)?,
            other => {
                return Err(RecordError::WrongType {
                    path: $src.clone(),
                    found: other.to_string(),
                    expected: "a navbox message type".into(),
                }
                .into());
            }
        }
    }};
}

/// The recordings (`*.nbrec`) in `rec_dir`, sorted.
fn recordings(rec_dir: &Path) -> Result<Vec<PathBuf>, ExportError> {
    if !rec_dir.is_dir() {
        return Err(ExportError::NoInput(rec_dir.to_path_buf()));
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(rec_dir)
        .map_err(|e| FileError::new(rec_dir, "listing", e))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "nbrec"))
        .collect();
    if files.is_empty() {
        return Err(ExportError::Empty(rec_dir.to_path_buf()));
    }
    files.sort();
    Ok(files)
}

/// Export every `*.nbrec` in `rec_dir` to `<out_dir>/<name>.csv`. Returns (file, rows).
pub fn export_dir(rec_dir: &Path, out_dir: &Path) -> Result<Vec<(PathBuf, usize)>, ExportError> {
    let files = recordings(rec_dir)?;
    let mut out = Vec::new();
    for src in files {
        let stem = src
            .file_stem()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_default();
        let dst = out_dir.join(format!("{stem}.csv"));
        let n = by_type!(src, write_csv(&src, &dst));
        out.push((dst, n));
    }
    Ok(out)
}

/// The JSON Schema of a message type, from its description: every column required, typed
/// `integer`, `number` or `string`. A number may also be `null`: JSON has no NaN or
/// infinity, and serde_json writes a non-finite float (a NaN payload a fault put on the
/// wire, say) as `null`.
fn json_schema_of(columns: &[navbox_protocol::describe::Column], title: &str) -> serde_json::Value {
    use serde_json::{Map, Value, json};
    let mut props = Map::new();
    for c in columns.iter().cloned() {
        let ty = match c.kind {
            Kind::Number => json!(["number", "null"]),
            Kind::Integer => json!("integer"),
            Kind::Text => json!("string"),
        };
        props.insert(c.name, json!({ "type": ty }));
    }
    let required: Vec<Value> = props.keys().cloned().map(Value::String).collect();
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": props,
        "required": required,
    })
}

/// A message as a JSON object: its columns and values (serialised as a map, in column order).
struct JsonRow<'a> {
    columns: &'a [String],
    values: &'a [DValue],
}

impl Serialize for JsonRow<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut m = s.serialize_map(Some(self.columns.len()))?;
        for (c, v) in self.columns.iter().zip(self.values) {
            m.serialize_entry(c, v)?;
        }
        m.end()
    }
}

/// The JSON message of `m` (`columns`: its type's [`column_names`]).
fn json_of<T: Describe>(m: &T, columns: &[String]) -> Result<Vec<u8>, serde_json::Error> {
    let mut values = Vec::with_capacity(columns.len());
    values_into(m, &mut values);
    serde_json::to_vec(&JsonRow {
        columns,
        values: &values,
    })
}

/// One recording loaded for the MCAP export.
trait McapStream {
    fn len(&self) -> usize;
    fn header(&self, i: usize) -> &navbox_protocol::Header;
    fn json(&self, i: usize) -> Result<Vec<u8>, serde_json::Error>;
    fn type_name(&self) -> &'static str;
    fn schema(&self) -> serde_json::Value;
}

struct Loaded<T> {
    msgs: Vec<T>,
    columns: Vec<String>,
}

impl<T: Exported> McapStream for Loaded<T> {
    fn len(&self) -> usize {
        self.msgs.len()
    }
    fn header(&self, i: usize) -> &navbox_protocol::Header {
        self.msgs[i].header()
    }
    fn json(&self, i: usize) -> Result<Vec<u8>, serde_json::Error> {
        self.msgs[i].json(&self.columns)
    }
    fn type_name(&self) -> &'static str {
        T::TYPE_NAME
    }
    fn schema(&self) -> serde_json::Value {
        T::schema()
    }
}

fn load<T: Exported>(path: &Path) -> Result<Box<dyn McapStream>, ExportError> {
    Ok(Box::new(Loaded::<T> {
        msgs: read_recording(path)?,
        columns: column_names::<T>(),
    }))
}

/// Per channel of an MCAP export: topic and messages written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct McapChannel {
    pub topic: String,
    /// The recording it came from.
    pub recording: PathBuf,
    /// The versioned message type (also the schema's name).
    pub type_name: &'static str,
    pub messages: u64,
}

/// The MCAP topic of a recording: `/navbox/<recording name>`.
pub fn mcap_topic(recording: &Path) -> String {
    let stem = recording
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    format!("/navbox/{stem}")
}

/// What the run's `scenario.toml` (beside `rec/`) says about time, for the file's metadata:
/// scenario name, seed, mode and the GPS epoch of scenario time 0. Missing or unreadable:
/// nothing (a bare `rec/` directory exports all the same).
fn run_metadata(rec_dir: &Path) -> std::collections::BTreeMap<String, String> {
    let mut m = std::collections::BTreeMap::new();
    m.insert(
        "log_time".into(),
        "time of validity (header.t_valid_ns): scenario time, ns since the scenario's start".into(),
    );
    m.insert(
        "publish_time".into(),
        "publish time (header.t_pub_mono_ns): CLOCK_MONOTONIC of the publishing machine, ns".into(),
    );
    m.insert(
        "sequence".into(),
        "header.seq (per publisher instance; a restarted publisher starts again at 0)".into(),
    );
    let candidates = [
        rec_dir.join("scenario.toml"),
        rec_dir
            .parent()
            .map(|p| p.join("scenario.toml"))
            .unwrap_or_default(),
    ];
    let Some(text) = candidates
        .iter()
        .find_map(|p| std::fs::read_to_string(p).ok())
    else {
        return m;
    };
    let Ok(v) = text.parse::<toml::Table>() else {
        return m;
    };
    let mut put = |key: &str, val: Option<&toml::Value>| {
        if let Some(val) = val {
            let s = match val {
                toml::Value::String(s) => s.clone(),
                other => other.to_string(),
            };
            m.insert(key.to_string(), s);
        }
    };
    put("scenario", v.get("name"));
    put("seed", v.get("seed"));
    put("mode", v.get("mode"));
    put("duration_s", v.get("duration_s"));
    let start = v.get("start");
    put("start_gps_week", start.and_then(|s| s.get("gps_week")));
    put("start_gps_tow_s", start.and_then(|s| s.get("gps_tow_s")));
    m
}

/// Export every `*.nbrec` in `rec_dir` to one MCAP file `out`: one channel per recording
/// (topic [`mcap_topic`]), JSON messages (the CSV row of each message: the same flat,
/// unit-suffixed columns) described by a JSON Schema per message type, both generated from
/// the message's description, so the CSV and MCAP exports cannot drift apart. Foxglove and
/// PlotJuggler read
/// JSON + JSON Schema without generated code or a schema compiler, and every field plots
/// by name.
///
/// Time: a message's `log_time` is its time of validity (scenario ns since the start: every
/// topic on one navigation timeline, the same in lockstep and in real time; a lockstep run's
/// publish times are a compressed, bursty wall clock and would be no timeline), its
/// `publish_time` the publisher's `CLOCK_MONOTONIC` publish time, its `sequence` the header's
/// sequence number (truncated to 32 bits). Messages are written in log-time order (ties in
/// recording order, then recording order within one recording), in zstd-compressed chunks
/// with message indexes. A metadata record `navbox.run` states this mapping and, when the
/// run's `scenario.toml` is found, the scenario, seed, mode and GPS epoch of time 0.
///
/// `progress(done, total)` is called as messages are written. Returns the channels written.
pub fn export_mcap(
    rec_dir: &Path,
    out: &Path,
    progress: &dyn Fn(u64, u64),
) -> Result<Vec<McapChannel>, ExportError> {
    let files = recordings(rec_dir)?;
    let mcap_err = |e: mcap::McapError| ExportError::Mcap {
        path: out.to_path_buf(),
        detail: e.to_string(),
    };
    let json_err = |e| ExportError::Json {
        path: out.to_path_buf(),
        source: e,
    };
    let mut streams: Vec<(PathBuf, Box<dyn McapStream>)> = Vec::new();
    for src in files {
        let loaded = by_type!(src, load(&src));
        streams.push((src, loaded));
    }
    let total: u64 = streams.iter().map(|(_, s)| s.len() as u64).sum();
    let mut file = AtomicFile::create(out)?;
    let mut channels = Vec::with_capacity(streams.len());
    {
        let opts = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .library(concat!("navbox ", env!("CARGO_PKG_VERSION")));
        let mut w = opts.create(file.writer()).map_err(mcap_err)?;
        w.write_metadata(&mcap::records::Metadata {
            name: "navbox.run".into(),
            metadata: run_metadata(rec_dir),
        })
        .map_err(mcap_err)?;
        // One schema per message type (health_imu, health_nav, ... share one).
        let mut schema_ids: std::collections::BTreeMap<&'static str, u16> = Default::default();
        let mut ids = Vec::with_capacity(streams.len());
        for (src, s) in &streams {
            let schema_id = match schema_ids.get(s.type_name()) {
                Some(id) => *id,
                None => {
                    let schema = serde_json::to_vec(&s.schema()).map_err(json_err)?;
                    let id = w
                        .add_schema(s.type_name(), "jsonschema", &schema)
                        .map_err(mcap_err)?;
                    schema_ids.insert(s.type_name(), id);
                    id
                }
            };
            let mut meta = std::collections::BTreeMap::new();
            meta.insert("type_name".to_string(), s.type_name().to_string());
            meta.insert(
                "recording".to_string(),
                src.file_name()
                    .map(|n| n.to_string_lossy().to_string())
                    .unwrap_or_default(),
            );
            let topic = mcap_topic(src);
            ids.push(
                w.add_channel(schema_id, &topic, "json", &meta)
                    .map_err(mcap_err)?,
            );
            channels.push(McapChannel {
                topic,
                recording: src.clone(),
                type_name: s.type_name(),
                messages: 0,
            });
        }
        // Log-time order across recordings: (time of validity, recording, index) is unique,
        // so the order is total and the same on every export.
        let mut order: Vec<(u64, u32, u32)> = Vec::with_capacity(total as usize);
        for (k, (_, s)) in streams.iter().enumerate() {
            for i in 0..s.len() {
                order.push((s.header(i).t_valid_ns, k as u32, i as u32));
            }
        }
        order.sort_unstable();
        let mut done = 0u64;
        for (t, k, i) in order {
            let (k, i) = (k as usize, i as usize);
            let s = &streams[k].1;
            let data = s.json(i).map_err(json_err)?;
            let h = s.header(i);
            let header = mcap::records::MessageHeader {
                channel_id: ids[k],
                sequence: h.seq as u32,
                log_time: t,
                publish_time: h.t_pub_mono_ns,
            };
            w.write_to_known_channel(&header, &data).map_err(mcap_err)?;
            channels[k].messages += 1;
            done += 1;
            if done.is_multiple_of(65_536) {
                progress(done, total);
            }
        }
        w.finish().map_err(mcap_err)?;
        progress(done, total);
    }
    file.commit()?;
    Ok(channels)
}

/// `navbox export`: the recordings of `input` (a run's output directory or its `rec/`) as
/// CSV files or one MCAP file (default `<input>/csv`, `<input>/run.mcap`), in the
/// post-processing guard of `term` (a signal stops it, its partial files removed); what
/// was written printed.
pub fn command(
    input: &Path,
    format: ExportFormat,
    out: Option<PathBuf>,
    term: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<()> {
    if !input.is_dir() {
        anyhow::bail!(
            "--in {}: no such directory (give a run's output directory)",
            input.display()
        );
    }
    let rec = if input.join("rec").is_dir() {
        input.join("rec")
    } else {
        input.to_path_buf()
    };
    use navbox_system::postrun::{guarded, phase};
    match format {
        ExportFormat::Csv => {
            let out = out.unwrap_or_else(|| input.join("csv"));
            let files = guarded(term, "the export", move || {
                phase(format!("writing the CSV files into {}", out.display()));
                Ok(export_dir(&rec, &out)?)
            })?;
            for (path, rows) in files {
                say!("{:>9} rows  {}", rows, path.display());
            }
        }
        ExportFormat::Mcap => {
            let out = out.unwrap_or_else(|| input.join("run.mcap"));
            let bar = crate::progress::bar(0);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "export [{elapsed_precise}] {bar:40} {pos}/{len} messages",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            let (b, o) = (bar.clone(), out.clone());
            let channels = guarded(term, "the export", move || {
                phase(format!("writing {}", o.display()));
                Ok(export_mcap(&rec, &o, &|done, total| {
                    b.set_length(total);
                    b.set_position(done);
                })?)
            })?;
            bar.finish_and_clear();
            for c in channels {
                say!("{:>9} messages  {}  ({})", c.messages, c.topic, c.type_name);
            }
            say!("written {}", out.display());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use navbox_runtime::record::Recorder;

    #[test]
    fn export_writes_one_row_per_message_with_named_columns() {
        let tmp = tempfile::Builder::new()
            .prefix("navbox-export-")
            .tempdir()
            .unwrap();
        let dir = tmp.path().join("rec");
        let mut r = Recorder::for_type::<ImuSample>(&dir, "imu").unwrap();
        for k in 0..5u64 {
            let mut s = ImuSample::default();
            s.header.seq = k;
            s.delta_angle_body_rad = [1e-6 * k as f64, 0.0, 0.0];
            r.write(&s).unwrap();
        }
        r.finish().unwrap();
        let out = export_dir(&dir, &dir.join("csv")).unwrap();
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].1, 5);
        let text = std::fs::read_to_string(&out[0].0).unwrap();
        let mut lines = text.lines();
        let header = lines.next().unwrap();
        assert!(header.contains("delta_angle_body_x_rad") && header.contains("t_valid_ns"));
        let cols = header.split(',').count();
        let rows: Vec<&str> = lines.collect();
        assert_eq!(rows.len(), 5);
        assert!(rows.iter().all(|r| r.split(',').count() == cols));
        assert_eq!(
            rows[3].split(',').nth(5).unwrap().parse::<f64>().unwrap(),
            3e-6
        );
    }

    #[test]
    fn mcap_holds_every_message_in_log_time_order_with_one_schema_per_type() {
        let tmp = tempfile::Builder::new()
            .prefix("navbox-export-m-")
            .tempdir()
            .unwrap();
        let dir = tmp.path().join("rec");
        // IMU samples out of time order (a publisher's time going backwards, one NaN
        // payload), and two health recordings of one type.
        let times = [3u64, 1, 2, 2, 7, 5];
        let mut r = Recorder::for_type::<ImuSample>(&dir, "imu").unwrap();
        for (k, t) in times.iter().enumerate() {
            let mut s = ImuSample::default();
            s.header.seq = k as u64;
            s.header.t_valid_ns = t * 1_000_000;
            s.header.t_pub_mono_ns = 10_000 + k as u64;
            s.delta_angle_body_rad = [if k == 4 { f64::NAN } else { 1e-6 }, 0.0, 0.0];
            r.write(&s).unwrap();
        }
        r.finish().unwrap();
        for (key, n) in [("health_imu", 3u64), ("health_nav", 4)] {
            let mut r = Recorder::for_type::<Health>(&dir, key).unwrap();
            for k in 0..n {
                let mut h = Health::default();
                h.header.seq = k;
                h.header.t_valid_ns = k * 1_000_000_000;
                h.deadline_misses = k;
                r.write(&h).unwrap();
            }
            r.finish().unwrap();
        }
        let out = dir.join("run.mcap");
        let calls = std::cell::Cell::new(0u64);
        let channels = export_mcap(&dir, &out, &|done, total| {
            assert!(done <= total);
            calls.set(done);
        })
        .unwrap();
        assert_eq!(calls.get(), 13, "progress ends at the total");
        assert_eq!(channels.len(), 3);
        let bytes = std::fs::read(&out).unwrap();
        let summary = mcap::Summary::read(&bytes)
            .unwrap()
            .expect("summary section");
        assert_eq!(summary.schemas.len(), 2, "one schema per message type");
        let stats = summary.stats.expect("statistics");
        assert_eq!(stats.message_count, 13);
        let mut per_topic: std::collections::BTreeMap<String, Vec<(u64, u64, u32)>> =
            Default::default();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            let schema = m.channel.schema.as_ref().expect("schema");
            assert_eq!(schema.encoding, "jsonschema");
            assert_eq!(m.channel.message_encoding, "json");
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            assert_eq!(v["seq"].as_u64(), Some(m.sequence as u64));
            assert_eq!(v["t_valid_ns"].as_u64(), Some(m.log_time));
            assert_eq!(v["t_pub_mono_ns"].as_u64(), Some(m.publish_time));
            if m.channel.topic == "/navbox/imu" {
                assert_eq!(schema.name, ImuSample::TYPE_NAME);
                let a = &v["delta_angle_body_x_rad"];
                assert!(if m.sequence == 4 {
                    a.is_null()
                } else {
                    a.is_f64()
                });
            }
            per_topic.entry(m.channel.topic.clone()).or_default().push((
                m.log_time,
                m.publish_time,
                m.sequence,
            ));
        }
        let imu = &per_topic["/navbox/imu"];
        assert_eq!(imu.len(), times.len());
        assert!(imu.windows(2).all(|w| w[0].0 <= w[1].0), "{imu:?}");
        // Equal times keep the recording's order.
        let at2: Vec<u32> = imu
            .iter()
            .filter(|m| m.0 == 2_000_000)
            .map(|m| m.2)
            .collect();
        assert_eq!(at2, [2, 3]);
        assert_eq!(per_topic["/navbox/health_imu"].len(), 3);
        assert_eq!(per_topic["/navbox/health_nav"].len(), 4);
        let schema: serde_json::Value = serde_json::from_slice(
            &summary
                .schemas
                .values()
                .find(|s| s.name == Health::TYPE_NAME)
                .unwrap()
                .data,
        )
        .unwrap();
        assert_eq!(
            schema["properties"]["deadline_misses"]["type"], "integer",
            "{schema}"
        );
        assert_eq!(
            schema["properties"]["cpu_s"]["type"],
            serde_json::json!(["number", "null"])
        );
    }

    /// A message of type `T` with every field set to its own non-default value: the message
    /// (as serde sees it, nested) with each number replaced by a distinct one.
    fn every_field_set<T: Message>() -> T {
        fn fill(v: &mut serde_json::Value, k: &mut u64) {
            use serde_json::Value;
            match v {
                Value::Number(n) => {
                    *k += 1;
                    *v = if n.is_f64() {
                        serde_json::json!(*k as f64 + 0.25)
                    } else {
                        serde_json::json!(*k % 200 + 33)
                    };
                }
                Value::Array(a) => a.iter_mut().for_each(|x| fill(x, k)),
                Value::Object(o) => o.values_mut().for_each(|x| fill(x, k)),
                _ => {}
            }
        }
        let mut v = serde_json::to_value(T::default()).unwrap();
        let mut k = 0;
        fill(&mut v, &mut k);
        serde_json::from_value(v).unwrap()
    }

    /// One exported type: its recording of one message with every field set, exported to CSV
    /// and MCAP; the CSV header, the MCAP schema's properties and the JSON message's keys are
    /// all the description's columns, and the CSV and JSON values agree column by column. A
    /// field added to a message (and to its description, which the protocol's tests demand)
    /// is thereby in both exports, equal.
    fn csv_and_mcap_agree_with_the_description<T: Message + Describe>(
        dir: &Path,
        key: &str,
    ) -> usize {
        let rec = dir.join(key);
        let mut r = Recorder::for_type::<T>(&rec, key).unwrap();
        let m = every_field_set::<T>();
        r.write(&m).unwrap();
        r.finish().unwrap();
        let cols = column_names::<T>();

        let out = export_dir(&rec, &rec.join("csv")).unwrap();
        let text = std::fs::read_to_string(&out[0].0).unwrap();
        let mut rd = csv::Reader::from_reader(text.as_bytes());
        let header: Vec<String> = rd.headers().unwrap().iter().map(String::from).collect();
        assert_eq!(header, cols, "{key}: CSV header");
        let rows: Vec<csv::StringRecord> = rd.records().map(Result::unwrap).collect();
        assert_eq!(rows.len(), 1);
        assert_eq!(rows[0].len(), cols.len(), "{key}: CSV values");

        let mcap = rec.join("run.mcap");
        export_mcap(&rec, &mcap, &|_, _| {}).unwrap();
        let bytes = std::fs::read(&mcap).unwrap();
        let msgs: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(Result::unwrap)
            .collect();
        assert_eq!(msgs.len(), 1);
        let schema = msgs[0].channel.schema.as_ref().unwrap();
        let schema: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
        let mut props: Vec<&String> = schema["properties"].as_object().unwrap().keys().collect();
        let mut sorted_cols: Vec<&String> = cols.iter().collect();
        props.sort();
        sorted_cols.sort();
        assert_eq!(props, sorted_cols, "{key}: schema properties");
        let json: serde_json::Map<String, serde_json::Value> =
            serde_json::from_slice(&msgs[0].data).unwrap();
        // In column order (serde_json's map may sort; the text keeps the order written).
        let text = String::from_utf8_lossy(&msgs[0].data).to_string();
        let mut at = 0;
        for c in &cols {
            let pos = text[at..].find(&format!("\"{c}\":")).map(|p| p + at);
            assert!(
                pos.is_some(),
                "{key}: JSON column {c} missing or out of order"
            );
            at = pos.unwrap_or(at);
        }
        assert_eq!(json.len(), cols.len(), "{key}: JSON keys");
        for (c, csv_value) in cols.iter().zip(rows[0].iter()) {
            let j = &json[c];
            let kind = schema["properties"][c]["type"].clone();
            match j {
                serde_json::Value::String(s) => {
                    assert_eq!(kind, "string", "{key}.{c}");
                    assert_eq!(s, csv_value, "{key}.{c}");
                }
                serde_json::Value::Number(n) if n.is_u64() && kind == "integer" => {
                    assert_eq!(n.as_u64().unwrap().to_string(), csv_value, "{key}.{c}");
                }
                serde_json::Value::Number(n) => {
                    assert_eq!(kind, serde_json::json!(["number", "null"]), "{key}.{c}");
                    assert_eq!(n.as_f64(), csv_value.parse().ok(), "{key}.{c}");
                }
                other => panic!("{key}.{c}: {other}"),
            }
        }
        // Every value is set: no column reads the default (0, or a default's label).
        let default_row = {
            let mut v = Vec::new();
            values_into(&T::default(), &mut v);
            v
        };
        let mut set = Vec::new();
        values_into(&m, &mut set);
        for ((c, d), v) in cols.iter().zip(&default_row).zip(&set) {
            if !matches!(d, DValue::Name(_)) {
                assert_ne!(d, v, "{key}.{c}: not set by the fixture");
            }
        }
        cols.len()
    }

    #[test]
    fn csv_and_mcap_are_the_description_for_every_exported_type() {
        let tmp = tempfile::Builder::new()
            .prefix("navbox-export-d-")
            .tempdir()
            .unwrap();
        let d = tmp.path();
        let n = [
            csv_and_mcap_agree_with_the_description::<ImuSample>(d, "imu"),
            csv_and_mcap_agree_with_the_description::<GnssPvt>(d, "gnss_pvt"),
            csv_and_mcap_agree_with_the_description::<Aiding>(d, "aiding"),
            csv_and_mcap_agree_with_the_description::<NavSolution>(d, "nav_solution"),
            csv_and_mcap_agree_with_the_description::<Health>(d, "health_nav"),
            csv_and_mcap_agree_with_the_description::<Progress>(d, "progress_nav"),
            csv_and_mcap_agree_with_the_description::<ChannelStatus>(d, "gnss_tracking"),
            csv_and_mcap_agree_with_the_description::<TrackingEvent>(d, "gnss_events"),
        ];
        assert!(n.iter().all(|&n| n > 5), "{n:?}");
    }

    /// `GnssObservables` (a receiver in `spp`/`rinex` mode with the measurement-level
    /// update records it): one CSV row per satellite, the epoch's columns repeated, then the
    /// satellite's (each from its description); none for an epoch without satellites. In
    /// MCAP one message per epoch, its satellites the array `sats`, each object the
    /// satellite's columns with the CSV's values. (`navbox export` refused the recording
    /// before: "expected a navbox message type".)
    #[test]
    fn observables_export_one_csv_row_per_satellite_and_an_array_in_mcap() {
        use navbox_protocol::SatObservation;
        let tmp = tempfile::Builder::new()
            .prefix("navbox-export-o-")
            .tempdir()
            .unwrap();
        let rec = tmp.path().join("rec");
        let mut r = Recorder::for_type::<GnssObservables>(&rec, "gnss_observables").unwrap();
        let mut a = every_field_set::<GnssObservables>();
        a.n_sats = 3;
        a.sats[1].system = b'R';
        a.sats[1].prn = 7;
        let mut b = a;
        b.header.t_valid_ns += 250_000_000;
        b.n_sats = 0;
        let mut c = a;
        c.header.t_valid_ns += 500_000_000;
        c.n_sats = 2;
        for m in [&a, &b, &c] {
            r.write(m).unwrap();
        }
        r.finish().unwrap();
        let epoch_cols = column_names::<GnssObservables>();
        let sat_cols = column_names::<SatObservation>();
        assert!(
            epoch_cols.contains(&"t_valid_ns".to_string()) && sat_cols.contains(&"sat".to_string())
        );

        let out = export_dir(&rec, &tmp.path().join("csv")).unwrap();
        assert_eq!(out[0].1, 5, "rows");
        let text = std::fs::read_to_string(&out[0].0).unwrap();
        let mut rd = csv::Reader::from_reader(text.as_bytes());
        let header: Vec<String> = rd.headers().unwrap().iter().map(String::from).collect();
        assert_eq!(header, [epoch_cols.clone(), sat_cols.clone()].concat());
        let rows: Vec<csv::StringRecord> = rd.records().map(Result::unwrap).collect();
        assert_eq!(rows.len(), 3 + 2, "a row per satellite");
        let col = |name: &str| header.iter().position(|h| h == name).unwrap();
        let sats: Vec<&str> = rows.iter().map(|r| &r[col("sat")]).collect();
        assert_eq!(sats[1], "R07");
        assert_eq!(&rows[4][col("t_valid_ns")], c.header.t_valid_ns.to_string());
        assert_eq!(&rows[0][col("n_sats")], "3");
        let pr = |r: &csv::StringRecord| r[col("pseudorange_m")].parse::<f64>().unwrap();
        assert_eq!(pr(&rows[2]), a.sats[2].pseudorange_m);

        let mcap = tmp.path().join("run.mcap");
        export_mcap(&rec, &mcap, &|_, _| {}).unwrap();
        let bytes = std::fs::read(&mcap).unwrap();
        let msgs: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(Result::unwrap)
            .collect();
        assert_eq!(msgs.len(), 3, "a message per epoch");
        let schema: serde_json::Value =
            serde_json::from_slice(&msgs[0].channel.schema.as_ref().unwrap().data).unwrap();
        let items = &schema["properties"]["sats"]["items"]["properties"];
        let mut item_keys: Vec<&String> = items.as_object().unwrap().keys().collect();
        let mut want: Vec<&String> = sat_cols.iter().collect();
        item_keys.sort();
        want.sort();
        assert_eq!(item_keys, want);
        let lens: Vec<usize> = msgs
            .iter()
            .map(|m| {
                let j: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
                assert_eq!(j.as_object().unwrap().len(), epoch_cols.len() + 1);
                j["sats"].as_array().unwrap().len()
            })
            .collect();
        assert_eq!(lens, [3, 0, 2]);
        let j: serde_json::Value = serde_json::from_slice(&msgs[0].data).unwrap();
        assert_eq!(j["sats"][1]["sat"], "R07");
        assert_eq!(j["sats"][2]["pseudorange_m"].as_f64(), Some(pr(&rows[2])));
    }

    /// The exports' headers as they have always been written (the CSV readers of other
    /// tools depend on them): a change to a description that renames, drops or reorders a
    /// column fails here, and is then a format change to make on purpose.
    #[test]
    fn the_csv_headers_are_unchanged() {
        const HEAD: &str = "seq,t_valid_ns,t_pub_mono_ns,source_id,seq_epoch";
        let expect = |rest: &str| format!("{HEAD},{rest}");
        let joined = |v: Vec<String>| v.join(",");
        assert_eq!(
            joined(column_names::<ImuSample>()),
            expect(
                "delta_angle_body_x_rad,delta_angle_body_y_rad,delta_angle_body_z_rad,\
                 delta_velocity_body_x_mps,delta_velocity_body_y_mps,delta_velocity_body_z_mps,\
                 interval_ns,flags"
            )
        );
        assert_eq!(
            joined(column_names::<GnssPvt>()),
            expect(
                "pos_ecef_x_m,pos_ecef_y_m,pos_ecef_z_m,vel_ecef_x_mps,vel_ecef_y_mps,\
                 vel_ecef_z_mps,pos_cov_ecef_xx_m2,pos_cov_ecef_xy_m2,pos_cov_ecef_xz_m2,\
                 pos_cov_ecef_yy_m2,pos_cov_ecef_yz_m2,pos_cov_ecef_zz_m2,vel_cov_ecef_xx_m2ps2,\
                 vel_cov_ecef_xy_m2ps2,vel_cov_ecef_xz_m2ps2,vel_cov_ecef_yy_m2ps2,\
                 vel_cov_ecef_yz_m2ps2,vel_cov_ecef_zz_m2ps2,clock_bias_s,clock_drift_s_per_s,\
                 clock_bias_var_s2,clock_drift_var_s2_per_s2,gps_week,gps_tow_s,flags,pdop,\
                 hdop,vdop,sats_used,sats_tracked,fix_type"
            )
        );
        assert_eq!(
            joined(column_names::<Aiding>()),
            expect(
                "imu_seq,imu_t_pub_mono_ns,pos_ecef_x_m,pos_ecef_y_m,pos_ecef_z_m,\
                 vel_ecef_x_mps,vel_ecef_y_mps,vel_ecef_z_mps,acc_ecef_x_mps2,acc_ecef_y_mps2,\
                 acc_ecef_z_mps2,jerk_ecef_x_mps3,jerk_ecef_y_mps3,jerk_ecef_z_mps3,\
                 pos_var_ecef_x_m2,pos_var_ecef_y_m2,pos_var_ecef_z_m2,vel_var_ecef_x_m2ps2,\
                 vel_var_ecef_y_m2ps2,vel_var_ecef_z_m2ps2,flags"
            )
        );
        assert_eq!(
            joined(column_names::<NavSolution>()),
            expect(
                "imu_seq,pos_ecef_x_m,pos_ecef_y_m,pos_ecef_z_m,vel_ecef_x_mps,vel_ecef_y_mps,\
                 vel_ecef_z_mps,q_body_to_ecef_w,q_body_to_ecef_x,q_body_to_ecef_y,\
                 q_body_to_ecef_z,pos_var_ecef_x_m2,pos_var_ecef_y_m2,pos_var_ecef_z_m2,\
                 vel_var_ecef_x_m2ps2,vel_var_ecef_y_m2ps2,vel_var_ecef_z_m2ps2,\
                 att_var_ecef_x_rad2,att_var_ecef_y_rad2,att_var_ecef_z_rad2,\
                 gyro_bias_body_x_radps,gyro_bias_body_y_radps,gyro_bias_body_z_radps,\
                 accel_bias_body_x_mps2,accel_bias_body_y_mps2,accel_bias_body_z_mps2,mode,\
                 mode_name"
            )
        );
        assert_eq!(
            joined(column_names::<Health>()),
            expect(
                "state,conditions,inputs_received,inputs_rejected,input_seq_gaps,inputs_late,\
                 outputs_published,deadline_misses,cpu_s,max_rss_kb"
            )
        );
        assert_eq!(
            joined(column_names::<ChannelStatus>()),
            expect(
                "sat,channel,state,flags,cn0_est_dbhz,pll_bw_hz,dll_bw_hz,phase_residual_cyc,\
                 phase_lock_indicator,doppler_hz,aiding_age_s"
            )
        );
        assert_eq!(
            joined(column_names::<TrackingEvent>()),
            expect("sat,kind,reason,search,cn0_est_dbhz,duration_s")
        );
        assert_eq!(
            joined(column_names::<Progress>()),
            expect("completed_through_ns,outputs_complete,inputs_drained")
        );
    }

    /// `docs/outputs.md`'s table of the export's columns is [`columns_reference`] (on a
    /// failure, the table to paste is printed).
    #[test]
    fn the_documented_columns_are_the_descriptions() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/outputs.md");
        let text = std::fs::read_to_string(path).unwrap();
        let (begin, end) = ("<!-- columns:begin -->\n", "<!-- columns:end -->");
        let a = text
            .find(begin)
            .expect("docs/outputs.md has the columns table")
            + begin.len();
        let b = text
            .find(end)
            .expect("docs/outputs.md closes the columns table");
        let expected = columns_reference();
        assert!(
            text[a..b] == expected,
            "docs/outputs.md's columns table is not the descriptions'; it should read:\n{expected}"
        );
    }

    #[test]
    fn a_missing_or_empty_input_is_an_error() {
        let tmp = tempfile::Builder::new()
            .prefix("navbox-export-e-")
            .tempdir()
            .unwrap();
        let dir = tmp.path().join("rec");
        let e = export_dir(&dir, &dir.join("csv")).unwrap_err();
        assert!(matches!(e, ExportError::NoInput(_)), "{e}");
        assert!(
            !dir.join("csv").exists(),
            "nothing created for a missing input"
        );
        std::fs::create_dir_all(&dir).unwrap();
        assert!(matches!(
            export_dir(&dir, &dir.join("csv")).unwrap_err(),
            ExportError::Empty(_)
        ));
    }
}
