//! Each message described once: its fields, their columns, units, frames and code tables.
//!
//! A message type implements [`Describe`]: one [`Field`] per struct field, in the order of
//! its columns, each with the field's accessor ([`field!`](crate::field)). Every flat view of
//! a message is generated from that list: the CSV files and the MCAP JSON messages and
//! schemas of `navbox export`, the wire columns of `nav.csv`, the export columns the GNSS
//! replay reads back. A new field of a message is its struct line and one line of its
//! description; the protocol's tests refuse a description that does not cover the struct's
//! bytes exactly (a field left out or described twice) or whose names do not end in their
//! unit.
//!
//! Column names follow the wire names (`<quantity>_<frame>_<unit>`):
//! - a scalar field is one column of its name (an enumerated one may add `<name>_name`, its
//!   code's name);
//! - a vector or matrix is one column per element, the element inserted before the unit
//!   (`delta_angle_body_rad` -> `delta_angle_body_x_rad`; the packed covariance
//!   `pos_cov_ecef_m2` -> `pos_cov_ecef_xx_m2`, ..., its upper triangle), appended when the
//!   field has no unit (`q_body_to_ecef` -> `q_body_to_ecef_w`);
//! - the satellite (`system`, `prn`) is one column `sat`, its label ([`crate::sat_label`]);
//! - reserved padding has no column.

use crate::Header;

/// The frame a field is expressed in (also a token of its name: `_body_`, `_ecef_`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Frame {
    /// Not a vector quantity.
    None,
    /// The IMU body frame (X forward, Y right, Z down).
    Body,
    /// ECEF (WGS-84).
    Ecef,
}

impl Frame {
    /// The frame's token in field names (`""` for [`Frame::None`]).
    pub fn token(self) -> &'static str {
        match self {
            Frame::None => "",
            Frame::Body => "body",
            Frame::Ecef => "ecef",
        }
    }
}

/// The codes of an enumerated field and their names, as every display and file writes
/// them.
#[derive(Debug)]
pub struct CodeTable {
    /// `(code, name)`, each code once.
    pub codes: &'static [(u32, &'static str)],
    /// The name of a code this version does not know.
    pub unknown: &'static str,
}

impl CodeTable {
    /// The name of `code` ([`CodeTable::unknown`] for a code not in the table).
    pub const fn name(&self, code: u32) -> &'static str {
        let mut i = 0;
        while i < self.codes.len() {
            if self.codes[i].0 == code {
                return self.codes[i].1;
            }
            i += 1;
        }
        self.unknown
    }
}

/// How a field is laid out in columns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// The [`Header`]: its own fields' columns.
    Header,
    /// One column, the field's name.
    Scalar,
    /// One column per `(element, index)` of the array (see the module docs).
    Elements(&'static [(&'static str, usize)]),
    /// The satellite label of the field `system` and the `prn` after it: one column `sat`.
    Sat,
    /// Reserved padding: no column.
    Reserved,
    /// A list of records each described on its own (a [`DescribeRows`] type's, the
    /// satellites of `GnssObservables`): no column of the message's own; a flat view writes
    /// one row per record.
    Rows,
}

/// A vector's elements.
pub const XYZ: &[(&str, usize)] = &[("x", 0), ("y", 1), ("z", 2)];
/// A quaternion's elements, `[w, x, y, z]`.
pub const WXYZ: &[(&str, usize)] = &[("w", 0), ("x", 1), ("y", 2), ("z", 3)];
/// The upper triangle of a row-major 3x3 symmetric matrix (a covariance).
pub const UPPER_3X3: &[(&str, usize)] = &[
    ("xx", 0),
    ("xy", 1),
    ("xz", 2),
    ("yy", 4),
    ("yz", 5),
    ("zz", 8),
];

/// A field's value as it is stored.
#[derive(Debug, Clone, Copy)]
pub enum Raw<'a> {
    U8(u8),
    U16(u16),
    U32(u32),
    U64(u64),
    F32(f32),
    F64(f64),
    F64s(&'a [f64]),
    Bytes(&'a [u8]),
    Header(&'a Header),
    /// System letter and number.
    Sat(u8, u8),
    /// A list of records ([`Layout::Rows`]): the bytes it occupies.
    Rows(usize),
}

impl Raw<'_> {
    /// The bytes the value occupies in its struct.
    pub fn size(&self) -> usize {
        match self {
            Raw::U8(_) => 1,
            Raw::U16(_) => 2,
            Raw::U32(_) | Raw::F32(_) => 4,
            Raw::U64(_) | Raw::F64(_) => 8,
            Raw::F64s(v) => 8 * v.len(),
            Raw::Bytes(v) => v.len(),
            Raw::Header(_) => core::mem::size_of::<Header>(),
            Raw::Sat(..) => 2,
            Raw::Rows(n) => *n,
        }
    }

    fn scalar(&self) -> Option<Value> {
        match *self {
            Raw::U8(v) => Some(Value::Uint(v.into())),
            Raw::U16(v) => Some(Value::Uint(v.into())),
            Raw::U32(v) => Some(Value::Uint(v.into())),
            Raw::U64(v) => Some(Value::Uint(v)),
            Raw::F32(v) => Some(Value::F32(v)),
            Raw::F64(v) => Some(Value::F64(v)),
            Raw::Sat(s, p) => Some(Value::Sat(s, p)),
            Raw::F64s(_) | Raw::Bytes(_) | Raw::Header(_) | Raw::Rows(_) => None,
        }
    }

    fn code(&self) -> Option<u32> {
        match *self {
            Raw::U8(v) => Some(v.into()),
            Raw::U16(v) => Some(v.into()),
            Raw::U32(v) => Some(v),
            _ => None,
        }
    }
}

macro_rules! raw_from {
    ($($t:ty => $v:ident),*) => {$(
        impl<'a> From<&'a $t> for Raw<'a> {
            fn from(v: &'a $t) -> Raw<'a> {
                Raw::$v(*v)
            }
        }
    )*};
}
raw_from!(u8 => U8, u16 => U16, u32 => U32, u64 => U64, f32 => F32, f64 => F64);

impl<'a, const N: usize> From<&'a [f64; N]> for Raw<'a> {
    fn from(v: &'a [f64; N]) -> Raw<'a> {
        Raw::F64s(v)
    }
}
impl<'a, const N: usize> From<&'a [u8; N]> for Raw<'a> {
    fn from(v: &'a [u8; N]) -> Raw<'a> {
        Raw::Bytes(v)
    }
}
impl<'a> From<&'a Header> for Raw<'a> {
    fn from(v: &'a Header) -> Raw<'a> {
        Raw::Header(v)
    }
}

/// One column's value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    Uint(u64),
    F32(f32),
    F64(f64),
    /// A code's name.
    Name(&'static str),
    /// A satellite, written as its label.
    Sat(u8, u8),
}

/// What a column holds (its JSON Schema type).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Integer,
    /// A float (a non-finite one is `null` in JSON).
    Number,
    Text,
}

impl Value {
    pub fn kind(&self) -> Kind {
        match self {
            Value::Uint(_) => Kind::Integer,
            Value::F32(_) | Value::F64(_) => Kind::Number,
            Value::Name(_) | Value::Sat(..) => Kind::Text,
        }
    }
}

/// A value serialises as the number or string it is (`csv` and `serde_json` write it
/// exactly as they write the field of that type).
impl serde::Serialize for Value {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match *self {
            Value::Uint(v) => s.serialize_u64(v),
            Value::F32(v) => s.serialize_f32(v),
            Value::F64(v) => s.serialize_f64(v),
            Value::Name(v) => s.serialize_str(v),
            Value::Sat(sys, prn) => s.serialize_str(&crate::sat_label(sys, prn)),
        }
    }
}

/// One field of a message: its name on the wire, unit, frame, codes, layout in columns and
/// accessor. Written with [`field!`](crate::field) and the builder methods.
#[derive(Debug)]
pub struct Field<T: 'static> {
    /// The struct field (`system` for the satellite of `system` and `prn`).
    pub name: &'static str,
    /// The unit token ending the name (`rad`, `m2ps2`, `s_per_s`, ...; `""`: a count, a
    /// code, a bit set or dimensionless).
    pub unit: &'static str,
    pub frame: Frame,
    pub layout: Layout,
    /// The code table of an enumerated field.
    pub codes: Option<&'static CodeTable>,
    /// Also a column `<name>_name` with the code's name (after the code's).
    pub name_column: bool,
    /// What a reader needs beyond the name: the bit set a flag field holds, ... (`""`).
    pub note: &'static str,
    /// Byte offset of the field in its struct.
    pub offset: usize,
    /// The field's value.
    pub get: for<'a> fn(&'a T) -> Raw<'a>,
}

impl<T: 'static> Field<T> {
    /// A scalar field without unit; see [`field!`](crate::field).
    pub const fn new(name: &'static str, offset: usize, get: for<'a> fn(&'a T) -> Raw<'a>) -> Self {
        Field {
            name,
            unit: "",
            frame: Frame::None,
            layout: Layout::Scalar,
            codes: None,
            name_column: false,
            note: "",
            offset,
            get,
        }
    }
    /// Its unit (the token ending its name).
    pub const fn unit(mut self, unit: &'static str) -> Self {
        self.unit = unit;
        self
    }
    /// Its frame.
    pub const fn frame(mut self, frame: Frame) -> Self {
        self.frame = frame;
        self
    }
    /// A vector `[x, y, z]` of `unit` in `frame`.
    pub const fn xyz(self, unit: &'static str, frame: Frame) -> Self {
        self.elements(XYZ, unit, frame)
    }
    /// An array, one column per element of `elements`.
    pub const fn elements(
        mut self,
        elements: &'static [(&'static str, usize)],
        unit: &'static str,
        frame: Frame,
    ) -> Self {
        self.layout = Layout::Elements(elements);
        self.unit = unit;
        self.frame = frame;
        self
    }
    /// An enumerated field, its codes named by `table`.
    pub const fn codes(mut self, table: &'static CodeTable) -> Self {
        self.codes = Some(table);
        self
    }
    /// An enumerated field with a `<name>_name` column too.
    pub const fn codes_named(mut self, table: &'static CodeTable) -> Self {
        self.codes = Some(table);
        self.name_column = true;
        self
    }
    /// A note for readers (the bit set of a flag field, ...).
    pub const fn note(mut self, note: &'static str) -> Self {
        self.note = note;
        self
    }
    /// The message's [`Header`].
    pub const fn header(mut self) -> Self {
        self.layout = Layout::Header;
        self
    }
    /// The satellite of `system` and `prn`.
    pub const fn sat(mut self) -> Self {
        self.layout = Layout::Sat;
        self
    }
    /// Reserved padding.
    pub const fn reserved(mut self) -> Self {
        self.layout = Layout::Reserved;
        self
    }
    /// A list of records described on their own ([`DescribeRows`]).
    pub const fn rows(mut self) -> Self {
        self.layout = Layout::Rows;
        self
    }
}

/// The name of one column of a field (formed on demand: the values of a row need none).
#[derive(Debug, Clone, Copy)]
pub struct ColumnName {
    field: &'static str,
    unit: &'static str,
    form: NameForm,
}

#[derive(Debug, Clone, Copy)]
enum NameForm {
    Plain,
    CodeName,
    Element(&'static str),
    Sat,
}

impl ColumnName {
    /// The column's name.
    pub fn name(&self) -> String {
        match self.form {
            NameForm::Plain => self.field.to_string(),
            NameForm::CodeName => format!("{}_name", self.field),
            NameForm::Sat => "sat".into(),
            NameForm::Element(e) if self.unit.is_empty() => format!("{}_{e}", self.field),
            NameForm::Element(e) => {
                let stem = self
                    .field
                    .strip_suffix(self.unit)
                    .and_then(|s| s.strip_suffix('_'))
                    .unwrap_or(self.field);
                format!("{stem}_{e}_{}", self.unit)
            }
        }
    }
    /// The struct field the column comes from.
    pub fn field(&self) -> &'static str {
        self.field
    }
    /// Its unit token (`""`: none).
    pub fn unit(&self) -> &'static str {
        match self.form {
            NameForm::CodeName | NameForm::Sat => "",
            _ => self.unit,
        }
    }
}

/// A column of a message's flat view.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Column {
    pub name: String,
    pub kind: Kind,
    /// The unit token (`""`: none).
    pub unit: &'static str,
    /// The struct field it comes from.
    pub field: &'static str,
}

impl<T: Describe> Field<T> {
    /// Call `f` with each column of the field and its value in `m`, in column order.
    pub fn visit(&self, m: &T, f: &mut dyn FnMut(ColumnName, Value)) {
        let raw = (self.get)(m);
        let name = |form| ColumnName {
            field: self.name,
            unit: self.unit,
            form,
        };
        match self.layout {
            Layout::Header => {
                if let Raw::Header(h) = raw {
                    for hf in Header::FIELDS {
                        hf.visit(h, f);
                    }
                }
            }
            Layout::Scalar | Layout::Sat => {
                let form = if self.layout == Layout::Sat {
                    NameForm::Sat
                } else {
                    NameForm::Plain
                };
                if let Some(v) = raw.scalar() {
                    f(name(form), v);
                }
                if let (true, Some(t), Some(c)) = (self.name_column, self.codes, raw.code()) {
                    f(name(NameForm::CodeName), Value::Name(t.name(c)));
                }
            }
            Layout::Elements(elements) => {
                if let Raw::F64s(v) = raw {
                    for &(e, i) in elements {
                        if let Some(x) = v.get(i) {
                            f(name(NameForm::Element(e)), Value::F64(*x));
                        }
                    }
                }
            }
            Layout::Reserved | Layout::Rows => {}
        }
    }

    /// The field's columns.
    pub fn columns(&self) -> Vec<Column> {
        let mut out = Vec::new();
        self.visit(&T::default(), &mut |c, v| {
            out.push(Column {
                name: c.name(),
                kind: v.kind(),
                unit: c.unit(),
                field: c.field(),
            })
        });
        out
    }

    /// The field's values in `m`, one per column.
    pub fn values(&self, m: &T) -> Vec<Value> {
        let mut out = Vec::new();
        self.visit(m, &mut |_, v| out.push(v));
        out
    }
}

/// A type described field by field (see the module docs).
pub trait Describe: Default + Sized + 'static {
    /// The fields, in column order.
    const FIELDS: &'static [Field<Self>];

    /// The field named `name`.
    fn field(name: &str) -> Option<&'static Field<Self>> {
        Self::FIELDS.iter().find(|f| f.name == name)
    }
}

/// The field of `T` named `name`, at compile time: `const F: &Field<T> = match find(..)`
/// makes a wrong name a build error, not a run-time one.
pub const fn find<T: Describe>(name: &str) -> Option<&'static Field<T>> {
    let fields = T::FIELDS;
    let mut i = 0;
    while i < fields.len() {
        let (a, b) = (fields[i].name.as_bytes(), name.as_bytes());
        if a.len() == b.len() {
            let mut j = 0;
            while j < a.len() && a[j] == b[j] {
                j += 1;
            }
            if j == a.len() {
                return Some(&fields[i]);
            }
        }
        i += 1;
    }
    None
}

/// The columns of a type's flat view, in order.
pub fn columns<T: Describe>() -> Vec<Column> {
    T::FIELDS.iter().flat_map(Field::columns).collect()
}

/// The column names of a type's flat view, in order.
pub fn column_names<T: Describe>() -> Vec<String> {
    columns::<T>().into_iter().map(|c| c.name).collect()
}

/// A message that holds a list of records (`GnssObservables`: its satellites), each
/// described on its own: a flat view of it is one row per record, the message's own columns
/// then the record's.
pub trait DescribeRows: Describe {
    type Row: Describe;
    /// The records present.
    fn rows(&self) -> &[Self::Row];
}

/// Append the values of `m` to `out`, one per column of [`columns`].
pub fn values_into<T: Describe>(m: &T, out: &mut Vec<Value>) {
    for f in T::FIELDS {
        f.visit(m, &mut |_, v| out.push(v));
    }
}

/// A [`Field`] of the struct `Self` (inside `impl Describe`): `field!(name)`, or
/// `field!(system, prn)` for the satellite of the two; refine it with the builder methods
/// (`.xyz("rad", Frame::Body)`, `.unit("ns")`, `.codes(&TABLE)`, `.reserved()`, ...).
#[macro_export]
macro_rules! field {
    ($f:ident) => {
        $crate::describe::Field::<Self>::new(
            stringify!($f),
            core::mem::offset_of!(Self, $f),
            |m: &Self| $crate::describe::Raw::from(&m.$f),
        )
    };
    ($system:ident, $prn:ident) => {
        $crate::describe::Field::<Self>::new(
            stringify!($system),
            core::mem::offset_of!(Self, $system),
            |m: &Self| $crate::describe::Raw::Sat(m.$system, m.$prn),
        )
        .sat()
    };
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::*;

    /// Every byte of `T` is one described field's, exactly once, in struct order or not:
    /// a field left out of the description (or described twice) fails here.
    fn covers_every_byte<T: Describe>() {
        let d = T::default();
        let mut spans: Vec<(usize, usize, &str)> = T::FIELDS
            .iter()
            .map(|f| (f.offset, (f.get)(&d).size(), f.name))
            .collect();
        spans.sort_unstable();
        let mut end = 0;
        for (off, size, name) in &spans {
            assert_eq!(
                *off,
                end,
                "{}: bytes {end}..{off} not described (before `{name}`)",
                core::any::type_name::<T>()
            );
            end = off + size;
        }
        assert_eq!(
            end,
            core::mem::size_of::<T>(),
            "{}: the last bytes are not described",
            core::any::type_name::<T>()
        );
    }

    /// Names carry their unit and frame; each layout has the value it lays out; column names
    /// are unique; a message's values are one per column.
    fn is_well_formed<T: Describe>() {
        let ty = core::any::type_name::<T>();
        let d = T::default();
        for f in T::FIELDS {
            let words: Vec<&str> = f.name.split('_').collect();
            if !f.unit.is_empty() {
                assert!(
                    f.name.ends_with(&format!("_{}", f.unit)),
                    "{ty}.{}: the name does not end in its unit `{}`",
                    f.name,
                    f.unit
                );
            }
            if f.frame != Frame::None {
                assert!(
                    words.contains(&f.frame.token()),
                    "{ty}.{}: the name does not name its frame `{}`",
                    f.name,
                    f.frame.token()
                );
            }
            let raw = (f.get)(&d);
            match f.layout {
                Layout::Header => assert!(matches!(raw, Raw::Header(_)), "{ty}.{}", f.name),
                Layout::Scalar => assert!(raw.scalar().is_some(), "{ty}.{}", f.name),
                Layout::Sat => assert!(matches!(raw, Raw::Sat(..)), "{ty}.{}", f.name),
                Layout::Elements(e) => {
                    let Raw::F64s(v) = raw else {
                        panic!("{ty}.{}: elements of a non-array", f.name)
                    };
                    assert!(e.iter().all(|(_, i)| *i < v.len()), "{ty}.{}", f.name);
                }
                Layout::Reserved => assert!(f.name.starts_with("reserved"), "{ty}.{}", f.name),
                Layout::Rows => assert!(matches!(raw, Raw::Rows(_)), "{ty}.{}", f.name),
            }
            if f.codes.is_some() || f.name_column {
                assert!(
                    raw.code().is_some(),
                    "{ty}.{}: codes of a non-integer",
                    f.name
                );
                assert!(
                    f.codes.is_some(),
                    "{ty}.{}: a name column without codes",
                    f.name
                );
            }
        }
        let cols = columns::<T>();
        let mut names: Vec<&str> = cols.iter().map(|c| c.name.as_str()).collect();
        names.sort_unstable();
        let n = names.len();
        names.dedup();
        assert_eq!(names.len(), n, "{ty}: a column name twice");
        let mut values = Vec::new();
        values_into(&d, &mut values);
        assert_eq!(values.len(), cols.len(), "{ty}");
        for (c, v) in cols.iter().zip(&values) {
            assert_eq!(c.kind, v.kind(), "{ty}.{}", c.name);
        }
    }

    macro_rules! every_described_type {
        ($check:ident) => {
            $check::<Header>();
            $check::<ImuSample>();
            $check::<GnssPvt>();
            $check::<Aiding>();
            $check::<NavSolution>();
            $check::<Health>();
            $check::<ChannelStatus>();
            $check::<TrackingEvent>();
            $check::<Progress>();
            $check::<GnssObservables>();
            $check::<SatObservation>();
        };
    }

    #[test]
    fn every_field_of_every_message_is_described_once() {
        every_described_type!(covers_every_byte);
    }

    #[test]
    fn descriptions_are_well_formed() {
        every_described_type!(is_well_formed);
    }

    /// A field left out is caught: a description missing one of the struct's fields
    /// (`interval_ns` here) does not cover its bytes.
    #[test]
    #[should_panic(expected = "not described")]
    fn a_missing_field_is_caught() {
        #[derive(Default)]
        struct Short(ImuSample);
        impl Describe for Short {
            const FIELDS: &'static [Field<Self>] = &[
                Field::new("header", 0, |m: &Short| Raw::from(&m.0.header)).header(),
                Field::new("flags", 88, |m: &Short| Raw::from(&m.0.flags)),
                Field::new("reserved", 92, |m: &Short| Raw::from(&m.0.reserved)).reserved(),
            ];
        }
        covers_every_byte::<Short>();
    }

    #[test]
    fn columns_are_named_after_the_wire_names() {
        let imu = column_names::<ImuSample>();
        assert_eq!(
            imu,
            [
                "seq",
                "t_valid_ns",
                "t_pub_mono_ns",
                "source_id",
                "seq_epoch",
                "delta_angle_body_x_rad",
                "delta_angle_body_y_rad",
                "delta_angle_body_z_rad",
                "delta_velocity_body_x_mps",
                "delta_velocity_body_y_mps",
                "delta_velocity_body_z_mps",
                "interval_ns",
                "flags",
            ]
        );
        let pvt = column_names::<GnssPvt>();
        assert!(pvt.contains(&"pos_cov_ecef_yz_m2".to_string()), "{pvt:?}");
        let nav = column_names::<NavSolution>();
        assert!(nav.contains(&"q_body_to_ecef_w".to_string()), "{nav:?}");
        assert!(
            nav.ends_with(&["mode".into(), "mode_name".into()]),
            "{nav:?}"
        );
        assert_eq!(column_names::<ChannelStatus>()[5], "sat");
    }

    #[test]
    fn values_follow_the_columns() {
        let mut c = ChannelStatus {
            system: sat_system::GLONASS,
            prn: 7,
            state: channel_state::TRACKING_AIDED,
            channel: 3,
            cn0_est_dbhz: 44.5,
            ..Default::default()
        };
        c.header.seq = 9;
        let mut v = Vec::new();
        values_into(&c, &mut v);
        assert_eq!(v[0], Value::Uint(9));
        assert_eq!(v[5], Value::Sat(b'R', 7));
        assert_eq!(v[6], Value::Uint(3));
        assert_eq!(v[7], Value::Uint(channel_state::TRACKING_AIDED.into()));
        assert_eq!(v[9], Value::F64(44.5));
        let n = NavSolution {
            mode: nav_mode::GNSS_OUTAGE,
            q_body_to_ecef: [1.0, 2.0, 3.0, 4.0],
            ..Default::default()
        };
        let f = NavSolution::field("mode").unwrap();
        assert_eq!(
            find::<NavSolution>("mode").map(|f| f.offset),
            Some(f.offset)
        );
        assert!(find::<NavSolution>("mod").is_none());
        assert_eq!(
            f.values(&n),
            [Value::Uint(3), Value::Name(nav_mode::name(3))]
        );
        let q = NavSolution::field("q_body_to_ecef").unwrap();
        assert_eq!(q.values(&n)[3], Value::F64(4.0));
        let p = GnssPvt {
            pos_cov_ecef_m2: [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0],
            ..Default::default()
        };
        let cov = GnssPvt::field("pos_cov_ecef_m2").unwrap();
        let vals: Vec<Value> = [0.0, 1.0, 2.0, 4.0, 5.0, 8.0].map(Value::F64).into();
        assert_eq!(cov.values(&p), vals);
    }

    #[test]
    fn code_tables_name_each_code_once() {
        for t in [
            &nav_mode::TABLE,
            &health_state::TABLE,
            &channel_state::TABLE,
            &loss_reason::TABLE,
            &aiding_drop_reason::TABLE,
            &tracking_event_kind::TABLE,
            &search_kind::TABLE,
            &fix_type::TABLE,
            &sat_system::TABLE,
            &SourceId::TABLE,
        ] {
            let mut codes: Vec<u32> = t.codes.iter().map(|c| c.0).collect();
            let mut names: Vec<&str> = t.codes.iter().map(|c| c.1).collect();
            codes.sort_unstable();
            codes.dedup();
            names.sort_unstable();
            names.dedup();
            assert_eq!(codes.len(), t.codes.len(), "{t:?}");
            assert_eq!(names.len(), t.codes.len(), "{t:?}");
            assert!(!names.contains(&t.unknown), "{t:?}");
            assert_eq!(t.name(u32::MAX), t.unknown);
            for (c, n) in t.codes {
                assert_eq!(t.name(*c), *n);
            }
        }
    }
}
