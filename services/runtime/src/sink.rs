//! Where a run's messages are recorded: files (`rec/<key>.nbrec`, the deployed system and
//! `navbox run`) or memory (Monte Carlo and sweeps, which evaluate in process).
//!
//! File names: a topic's messages under its key (`imu`, `gnss_pvt`, `aiding`,
//! `nav_solution`); each process's health as `health_<imu|gnss|nav>`; messages delivered to a
//! service on an input marked `record` as `<key>_delivered` (e.g. `aiding_delivered`: the
//! aiding the receiver's steps actually took in).

use crate::record::{Recorder, type_name_of};
use crate::runner::{RunError, Sink};
use navbox_protocol::{FromMsg, Msg, SourceId, TopicId};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The recording key of a published message.
pub fn published_key(from: SourceId, msg: &Msg) -> String {
    published_topic_key(from, msg.topic())
}

/// The recording key of what `from` publishes on `topic`.
pub fn published_topic_key(from: SourceId, topic: TopicId) -> String {
    match topic {
        TopicId::Health => format!("health_{}", short_name(from)),
        t => t.key().to_string(),
    }
}

/// The recording key of a delivered message.
pub fn delivered_key(msg: &Msg) -> String {
    delivered_topic_key(msg.topic())
}

/// The recording key of what is delivered on `topic`.
pub fn delivered_topic_key(topic: TopicId) -> String {
    format!("{}_delivered", topic.key())
}

/// `imu`, `gnss`, `nav`: the short process names used in file names.
pub fn short_name(p: SourceId) -> &'static str {
    match p {
        SourceId::ImuFrontend => "imu",
        SourceId::GnssReceiver => "gnss",
        SourceId::NavComputer => "nav",
        SourceId::Launcher => "navbox",
    }
}

/// Which stream a message goes to: published by a process, or delivered to one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stream {
    Published(SourceId, TopicId),
    Delivered(TopicId),
}

/// Records every message to a file per stream in a directory.
pub struct FileSink {
    dir: PathBuf,
    /// A handful of streams: a linear search beats hashing and allocates nothing per message.
    recs: Vec<(Stream, Recorder)>,
}

impl FileSink {
    pub fn new(dir: &Path) -> Self {
        FileSink {
            dir: dir.to_path_buf(),
            recs: Vec::with_capacity(16),
        }
    }

    /// The recorder of `stream`, created (an empty recording of `type_name`) if new.
    fn recorder(&mut self, stream: Stream, type_name: &'static str) -> Result<usize, RunError> {
        if let Some(i) = self.recs.iter().position(|(s, _)| *s == stream) {
            return Ok(i);
        }
        let key = match stream {
            Stream::Published(from, topic) => published_topic_key(from, topic),
            Stream::Delivered(topic) => delivered_topic_key(topic),
        };
        let r = Recorder::create(&self.dir, &key, type_name)?;
        self.recs.push((stream, r));
        Ok(self.recs.len() - 1)
    }

    fn write(&mut self, stream: Stream, msg: &Msg) -> Result<(), RunError> {
        let i = self.recorder(stream, type_name_of(msg))?;
        self.recs[i].1.write_msg(msg)?;
        Ok(())
    }
}

impl Sink for FileSink {
    fn open_streams(
        &mut self,
        from: SourceId,
        published: &[TopicId],
        delivered: &[TopicId],
    ) -> Result<(), RunError> {
        for t in published {
            self.recorder(Stream::Published(from, *t), t.type_name())?;
        }
        for t in delivered {
            self.recorder(Stream::Delivered(*t), t.type_name())?;
        }
        Ok(())
    }
    fn published(&mut self, from: SourceId, msg: &Msg) -> Result<(), RunError> {
        // Health has one stream per process; each other topic one publisher.
        self.write(Stream::Published(from, msg.topic()), msg)
    }
    fn delivered(&mut self, _to: SourceId, msg: &Msg) -> Result<(), RunError> {
        self.write(Stream::Delivered(msg.topic()), msg)
    }
    fn finish(&mut self, complete: bool) -> Result<(), RunError> {
        let recs = std::mem::take(&mut self.recs);
        if complete {
            for (_, r) in recs {
                r.finish()?;
            }
        }
        // Incomplete: dropped, their temporary files removed.
        Ok(())
    }
}

/// Keeps the messages of chosen streams in memory.
#[derive(Debug, Default)]
pub struct MemorySink {
    /// Record these topics' published messages (health never).
    pub keep: Vec<TopicId>,
    pub published: BTreeMap<TopicId, Vec<Msg>>,
    pub delivered: BTreeMap<TopicId, Vec<Msg>>,
}

impl MemorySink {
    pub fn keeping(topics: &[TopicId]) -> Self {
        MemorySink {
            keep: topics.to_vec(),
            ..Default::default()
        }
    }
    /// The published messages of `topic` (empty if not kept).
    pub fn published_of(&self, topic: TopicId) -> &[Msg] {
        self.published.get(&topic).map(Vec::as_slice).unwrap_or(&[])
    }
    pub fn delivered_of(&self, topic: TopicId) -> &[Msg] {
        self.delivered.get(&topic).map(Vec::as_slice).unwrap_or(&[])
    }
    /// The kept published messages of type `T`.
    pub fn published_as<T: FromMsg>(&self, topic: TopicId) -> Vec<T> {
        self.published_of(topic)
            .iter()
            .filter_map(T::from_msg)
            .collect()
    }
    /// The delivered messages of type `T`.
    pub fn delivered_as<T: FromMsg>(&self, topic: TopicId) -> Vec<T> {
        self.delivered_of(topic)
            .iter()
            .filter_map(T::from_msg)
            .collect()
    }
}

impl Sink for MemorySink {
    fn published(&mut self, _from: SourceId, msg: &Msg) -> Result<(), RunError> {
        if self.keep.contains(&msg.topic()) {
            self.published.entry(msg.topic()).or_default().push(*msg);
        }
        Ok(())
    }
    fn delivered(&mut self, _to: SourceId, msg: &Msg) -> Result<(), RunError> {
        self.delivered.entry(msg.topic()).or_default().push(*msg);
        Ok(())
    }
    fn finish(&mut self, _complete: bool) -> Result<(), RunError> {
        Ok(())
    }
}
