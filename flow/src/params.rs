//! Typed parameters: the one place where a configuration key's type and
//! bound are named, and where its value is parsed and checked.
//!
//! A config's overridable keys are declared once with [`partial_config!`]
//! beside the config. The declaration makes the config's *partial*: every
//! key an `Option` of its typed value, read from `KEY=VALUE` text (the CLI,
//! scripts) or from a JSON value (REST, Python), each value checked against
//! its [`Bound`] on the way in, serialised as a JSON object of the keys that
//! are set, and (with the `openapi` feature) described by an OpenAPI schema
//! made from the same bounds. Text is parsed into a partial once, at the
//! edge; every later stop holds typed values.

use serde_json::Value;

/// Why a key or its value was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SetError {
    #[error("unknown key {0:?}")]
    UnknownKey(String),
    #[error("invalid value {value:?} for {key} (expected {expected})")]
    BadValue { key: String, value: String, expected: String },
}

/// What values a key allows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Bound {
    /// A finite number in `[lo, hi]` (`(lo, hi]` when `open_lo`); with
    /// `inf`, also `+∞` ("no limit", written `inf`).
    Real { lo: f64, hi: f64, open_lo: bool, inf: bool },
    /// An integer in `[lo, hi]`.
    Int { lo: u64, hi: u64 },
    /// `true` or `false` (also `1`/`0`, `yes`/`no` as text).
    Bool,
    /// One of these names (any case).
    Choice(&'static [&'static str]),
}

impl Bound {
    /// A number in `[lo, hi]`.
    pub const fn real(lo: f64, hi: f64) -> Self {
        Bound::Real { lo, hi, open_lo: false, inf: false }
    }

    /// A number in `(lo, hi]`.
    pub const fn above(lo: f64, hi: f64) -> Self {
        Bound::Real { lo, hi, open_lo: true, inf: false }
    }

    /// A number in `(lo, hi]`, or `inf` for no limit.
    pub const fn above_or_inf(lo: f64, hi: f64) -> Self {
        Bound::Real { lo, hi, open_lo: true, inf: true }
    }

    /// An integer in `[lo, hi]`.
    pub const fn int(lo: u64, hi: u64) -> Self {
        Bound::Int { lo, hi }
    }

    /// What the bound allows, as the error messages say it.
    pub fn expected(&self) -> String {
        match *self {
            Bound::Real { lo, hi, open_lo, inf } => {
                let open = if open_lo { "(" } else { "[" };
                let tail = if inf { ", or inf for no limit" } else { "" };
                format!("a number in {open}{lo}, {hi}]{tail}")
            }
            Bound::Int { lo, hi } => format!("an integer in [{lo}, {hi}]"),
            Bound::Bool => "true or false".into(),
            Bound::Choice(names) => match names {
                [] => "nothing".into(),
                [one] => (*one).into(),
                [init @ .., last] => format!("{} or {last}", init.join(", ")),
            },
        }
    }

    /// The OpenAPI schema of a value within the bound.
    #[cfg(feature = "openapi")]
    pub fn schema(&self, description: &str) -> utoipa::openapi::RefOr<utoipa::openapi::Schema> {
        use utoipa::openapi::schema::{ObjectBuilder, OneOfBuilder, Type};
        let description = (!description.is_empty()).then(|| description.to_string());
        let object = match *self {
            Bound::Real { lo, hi, open_lo, inf } => {
                let mut b = ObjectBuilder::new().schema_type(Type::Number).maximum(Some(hi));
                b = if open_lo { b.exclusive_minimum(Some(lo)) } else { b.minimum(Some(lo)) };
                if inf {
                    let inf = ObjectBuilder::new().schema_type(Type::String).enum_values(Some(["inf"]));
                    return OneOfBuilder::new().item(b).item(inf).description(description).into();
                }
                b
            }
            Bound::Int { lo, hi } => {
                ObjectBuilder::new().schema_type(Type::Integer).minimum(Some(lo)).maximum(Some(hi))
            }
            Bound::Bool => ObjectBuilder::new().schema_type(Type::Boolean),
            Bound::Choice(names) => {
                ObjectBuilder::new().schema_type(Type::String).enum_values(Some(names.iter().copied()))
            }
        };
        object.description(description).into()
    }
}

/// A value a key can hold: read from text or JSON, written back, checked
/// against a [`Bound`].
pub trait Param: Clone + PartialEq + std::fmt::Debug + Sized {
    /// The value `text` spells, whatever the bound (`None`: not of this type).
    fn from_text(text: &str) -> Option<Self>;
    /// The value of a JSON value of this type's JSON kind (a number for
    /// numbers, a boolean, a string for a choice): what the schema says.
    fn from_json(value: &Value) -> Option<Self>;
    fn to_json(&self) -> Value;
    /// How the value is written in `KEY=VALUE` text.
    fn text(&self) -> String;
    fn within(&self, bound: &Bound) -> bool;
}

impl Param for f64 {
    fn from_text(text: &str) -> Option<Self> {
        text.trim().parse().ok().filter(|x: &f64| !x.is_nan())
    }

    fn from_json(value: &Value) -> Option<Self> {
        match value {
            Value::Number(n) => n.as_f64(),
            // JSON has no infinity: "no limit" is the string `inf`.
            Value::String(s) => Self::from_text(s).filter(|x| x.is_infinite()),
            _ => None,
        }
    }

    fn to_json(&self) -> Value {
        serde_json::Number::from_f64(*self).map_or_else(|| Value::String(self.text()), Value::Number)
    }

    fn text(&self) -> String {
        // The shortest text that reads back to the same number: below 1 in
        // exponent form when that is shorter (`1e-3`, `2e-5`, but `0.5`);
        // `inf` for no limit.
        if !self.is_finite() {
            return self.to_string();
        }
        let plain = format!("{self:?}");
        let exp = format!("{self:e}");
        if self.abs() < 1.0 && exp.len() < plain.len() {
            exp
        } else {
            plain
        }
    }

    fn within(&self, bound: &Bound) -> bool {
        match *bound {
            Bound::Real { lo, hi, open_lo, inf } => {
                let x = *self;
                (inf && x == f64::INFINITY) || (x.is_finite() && (if open_lo { x > lo } else { x >= lo }) && x <= hi)
            }
            _ => false,
        }
    }
}

macro_rules! integer_param {
    ($($t:ty),*) => {$(
        impl Param for $t {
            fn from_text(text: &str) -> Option<Self> {
                let t = text.trim();
                // `100.0` from a JSON number written as a float is the integer 100.
                t.parse().ok().or_else(|| {
                    let x: f64 = t.parse().ok()?;
                    (x.fract() == 0.0 && x >= 0.0 && x <= <$t>::MAX as f64).then_some(x as $t)
                })
            }

            fn from_json(value: &Value) -> Option<Self> {
                match value {
                    Value::Number(n) => Self::from_text(&n.to_string()),
                    _ => None,
                }
            }

            fn to_json(&self) -> Value {
                Value::from(*self)
            }

            fn text(&self) -> String {
                self.to_string()
            }

            fn within(&self, bound: &Bound) -> bool {
                matches!(*bound, Bound::Int { lo, hi } if (lo..=hi).contains(&(*self as u64)))
            }
        }
    )*};
}
integer_param!(u64, usize);

impl Param for bool {
    fn from_text(text: &str) -> Option<Self> {
        match text.trim().to_ascii_lowercase().as_str() {
            "true" | "1" | "yes" => Some(true),
            "false" | "0" | "no" => Some(false),
            _ => None,
        }
    }

    fn from_json(value: &Value) -> Option<Self> {
        value.as_bool()
    }

    fn to_json(&self) -> Value {
        Value::Bool(*self)
    }

    fn text(&self) -> String {
        self.to_string()
    }

    fn within(&self, bound: &Bound) -> bool {
        matches!(bound, Bound::Bool)
    }
}

/// A choice among named values: an enum that serde writes as its lowercase
/// name. [`Param`] comes with it ([`choice_param!`]).
pub trait Named: serde::Serialize + serde::de::DeserializeOwned + Clone + PartialEq + std::fmt::Debug {}

/// Make a [`Named`] enum a [`Param`]: its value is its serde name, any case.
#[macro_export]
macro_rules! choice_param {
    ($($t:ty),*) => {$(
        impl $crate::params::Named for $t {}
        impl $crate::params::Param for $t {
            fn from_text(text: &str) -> Option<Self> {
                serde_json::from_value(serde_json::Value::String(text.trim().to_ascii_lowercase())).ok()
            }

            fn from_json(value: &serde_json::Value) -> Option<Self> {
                value.as_str().and_then(Self::from_text)
            }

            fn to_json(&self) -> serde_json::Value {
                serde_json::to_value(self).expect("a named value serialises")
            }

            fn text(&self) -> String {
                self.to_json().as_str().unwrap_or_default().to_string()
            }

            fn within(&self, bound: &$crate::params::Bound) -> bool {
                matches!(bound, $crate::params::Bound::Choice(names) if names.contains(&self.text().as_str()))
            }
        }
    )*};
}

choice_param!(crate::preset::Observable, crate::preset::Split);

fn bad(key: &str, value: String, bound: &Bound) -> SetError {
    SetError::BadValue { key: key.into(), value, expected: bound.expected() }
}

/// Serde for a config's `f64` field whose bound allows infinity ("no
/// limit"): JSON has no infinity, so it is written as the string `inf`,
/// as overrides write it, and read back from either form
/// (`#[serde(with = "rlflow_flow::params::real_or_inf")]`).
pub mod real_or_inf {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
        if x.is_finite() {
            s.serialize_f64(*x)
        } else {
            s.serialize_str(if *x > 0.0 { "inf" } else { "-inf" })
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Real {
            Number(f64),
            Text(String),
        }
        match Real::deserialize(d)? {
            Real::Number(x) => Ok(x),
            Real::Text(t) if t == "inf" => Ok(f64::INFINITY),
            Real::Text(t) if t == "-inf" => Ok(f64::NEG_INFINITY),
            Real::Text(t) => {
                Err(serde::de::Error::custom(format!("{t:?} is not a number (expected a number or \"inf\")")))
            }
        }
    }
}

/// `value` (a field of a whole config) within `key`'s `bound`.
pub fn check_within<P: Param>(key: &str, value: &P, bound: &Bound) -> Result<(), SetError> {
    if value.within(bound) {
        Ok(())
    } else {
        Err(bad(key, value.text(), bound))
    }
}

/// `text` as the value of `key`, within `bound`.
pub fn parse_text<P: Param>(key: &str, text: &str, bound: &Bound) -> Result<P, SetError> {
    P::from_text(text).filter(|v| v.within(bound)).ok_or_else(|| bad(key, text.to_string(), bound))
}

/// The JSON `value` as the value of `key`, within `bound`.
pub fn parse_json<P: Param>(key: &str, value: &Value, bound: &Bound) -> Result<P, SetError> {
    let shown = || match value {
        Value::String(s) => s.clone(),
        v => v.to_string(),
    };
    P::from_json(value).filter(|v| v.within(bound)).ok_or_else(|| bad(key, shown(), bound))
}

/// The schema of a partial: an object of its keys, nothing else.
#[cfg(feature = "openapi")]
pub fn object_schema(
    description: &str,
    keys: &[(&str, Bound, String)],
) -> utoipa::openapi::RefOr<utoipa::openapi::Schema> {
    use utoipa::openapi::schema::{AdditionalProperties, ObjectBuilder, Type};
    let mut b = ObjectBuilder::new()
        .schema_type(Type::Object)
        .description(Some(description))
        .additional_properties(Some(AdditionalProperties::<utoipa::openapi::Schema>::FreeForm(false)));
    for (key, bound, doc) in keys {
        b = b.property(*key, bound.schema(doc));
    }
    b.into()
}

/// Declare a config's overridable keys, once: `key: Type = bound,` per key,
/// with its doc comment and optional `| "alias"` names; `for Config` also
/// makes `apply_to`, which writes each set value into the config's field of
/// the same name (or the field after `=>`). See the module doc.
#[macro_export]
macro_rules! partial_config {
    (
        $(#[doc = $doc:literal])*
        pub struct $partial:ident for $config:ty {
            $(
                $(#[doc = $fdoc:literal])*
                $key:ident $(| $alias:literal)* : $ty:ty = $bound:expr $(=> $($target:ident).+)?,
            )*
        }
    ) => {
        $crate::partial_config! {
            $(#[doc = $doc])*
            pub struct $partial {
                $($(#[doc = $fdoc])* $key $(| $alias)* : $ty = $bound,)*
            }
        }

        impl $config {
            /// Override one key by name from text ([`$partial`] has the keys
            /// and their bounds).
            pub fn set(&mut self, key: &str, text: &str) -> Result<(), $crate::params::SetError> {
                let mut o = $partial::default();
                o.set(key, text)?;
                o.apply_to(self);
                Ok(())
            }
        }

        impl $partial {
            /// Write every set value into `c`.
            pub fn apply_to(&self, c: &mut $config) {
                $(if let Some(v) = &self.$key {
                    $crate::partial_config!(@field c, $key $(, $($target).+)?) = v.clone();
                })*
            }

            /// Check every key's field of a whole config `c` against the
            /// key's bound: for a config read back from storage or the wire
            /// (a resolved run), where no override was parsed.
            pub fn check_config(c: &$config) -> Result<(), $crate::params::SetError> {
                $($crate::params::check_within(
                    stringify!($key),
                    &$crate::partial_config!(@field c, $key $(, $($target).+)?),
                    &$bound,
                )?;)*
                Ok(())
            }
        }
    };
    (
        $(#[doc = $doc:literal])*
        pub struct $partial:ident {
            $(
                $(#[doc = $fdoc:literal])*
                $key:ident $(| $alias:literal)* : $ty:ty = $bound:expr,
            )*
        }
    ) => {
        $(#[doc = $doc])*
        #[derive(Debug, Clone, Default, PartialEq)]
        pub struct $partial {
            $(
                $(#[doc = $fdoc])*
                pub $key: Option<$ty>,
            )*
        }

        impl $partial {
            /// Every key, in declaration order.
            pub const KEYS: &'static [&'static str] = &[$(stringify!($key)),*];

            /// The canonical key of `key` (itself or what it is an alias of).
            pub fn key(key: &str) -> Option<&'static str> {
                match key {
                    $(stringify!($key) $(| $alias)* => Some(stringify!($key)),)*
                    _ => None,
                }
            }

            /// Set `key` from `KEY=VALUE` text, checking the value.
            pub fn set(&mut self, key: &str, text: &str) -> Result<(), $crate::params::SetError> {
                match key {
                    $(stringify!($key) $(| $alias)* => {
                        self.$key = Some($crate::params::parse_text(stringify!($key), text, &$bound)?);
                    })*
                    _ => return Err($crate::params::SetError::UnknownKey(key.to_string())),
                }
                Ok(())
            }

            /// Set `key` from a JSON value, checking the value.
            pub fn set_json(&mut self, key: &str, value: &serde_json::Value) -> Result<(), $crate::params::SetError> {
                match key {
                    $(stringify!($key) $(| $alias)* => {
                        self.$key = Some($crate::params::parse_json(stringify!($key), value, &$bound)?);
                    })*
                    _ => return Err($crate::params::SetError::UnknownKey(key.to_string())),
                }
                Ok(())
            }

            /// Whether no key is set.
            pub fn is_empty(&self) -> bool {
                true $(&& self.$key.is_none())*
            }

            /// `over`'s set values over this one's.
            pub fn merge(&mut self, over: &Self) {
                $(if over.$key.is_some() {
                    self.$key = over.$key.clone();
                })*
            }

            /// The set keys and their values as `KEY=VALUE` text, in declaration order.
            pub fn pairs(&self) -> Vec<(&'static str, String)> {
                let mut out = Vec::new();
                $(if let Some(v) = &self.$key {
                    out.push((stringify!($key), $crate::params::Param::text(v)));
                })*
                out
            }

            /// The set keys as a JSON object.
            pub fn to_json_map(&self) -> serde_json::Map<String, serde_json::Value> {
                let mut out = serde_json::Map::new();
                $(if let Some(v) = &self.$key {
                    out.insert(stringify!($key).to_string(), $crate::params::Param::to_json(v));
                })*
                out
            }

            /// The keys, their bounds and docs (for the OpenAPI schema).
            pub fn bounds() -> Vec<(&'static str, $crate::params::Bound, String)> {
                vec![$((
                    stringify!($key),
                    $bound,
                    [$($fdoc),*].iter().map(|l: &&str| l.trim()).collect::<Vec<_>>().join(" "),
                )),*]
            }
        }

        impl serde::Serialize for $partial {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                self.to_json_map().serialize(s)
            }
        }

        impl<'de> serde::Deserialize<'de> for $partial {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let map = serde_json::Map::<String, serde_json::Value>::deserialize(d)?;
                let mut out = Self::default();
                for (k, v) in &map {
                    out.set_json(k, v).map_err(serde::de::Error::custom)?;
                }
                Ok(out)
            }
        }
    };
    (@field $c:ident, $key:ident) => { $c.$key };
    (@field $c:ident, $key:ident, $($target:ident).+) => { $c.$($target).+ };
}

#[cfg(test)]
mod tests {
    // The test partial's generated helpers are not all used.
    #![allow(dead_code)]
    use super::*;

    #[derive(Debug, Clone, PartialEq, Default)]
    pub struct Config {
        rate: f64,
        clip: f64,
        n: usize,
        on: bool,
        inner: Inner,
    }

    #[derive(Debug, Clone, PartialEq, Default)]
    pub struct Inner {
        width: u64,
    }

    partial_config! {
        /// A test partial.
        pub struct Partial for Config {
            /// A learning rate.
            rate | "lr": f64 = Bound::above(0.0, 1.0),
            clip: f64 = Bound::above_or_inf(0.0, 10.0),
            n: usize = Bound::int(1, 100),
            on: bool = Bound::Bool,
            width: u64 = Bound::int(0, 5) => inner.width,
        }
    }

    #[test]
    fn text_and_json_give_the_same_typed_value_and_the_same_error() {
        let mut a = Partial::default();
        a.set("lr", "2e-5").unwrap();
        a.set("clip", "inf").unwrap();
        a.set("n", "7").unwrap();
        a.set("on", "yes").unwrap();
        a.set("width", "5").unwrap();
        let json = serde_json::to_value(&a).unwrap();
        assert_eq!(json, serde_json::json!({"rate": 2e-5, "clip": "inf", "n": 7, "on": true, "width": 5}));
        let b: Partial = serde_json::from_value(json).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.pairs()[0], ("rate", "2e-5".to_string()));
        let mut c = Config::default();
        a.apply_to(&mut c);
        assert_eq!((c.rate, c.clip, c.n, c.on, c.inner.width), (2e-5, f64::INFINITY, 7, true, 5));

        let text = Partial::default().set("rate", "2").unwrap_err();
        let json = Partial::default().set_json("rate", &serde_json::json!(2)).unwrap_err();
        assert_eq!(text, json);
        assert_eq!(text.to_string(), "invalid value \"2\" for rate (expected a number in (0, 1])");
        let e = serde_json::from_value::<Partial>(serde_json::json!({"rate": 0})).unwrap_err().to_string();
        assert!(e.contains("invalid value \"0\" for rate (expected a number in (0, 1])"), "{e}");
        for (key, value) in [("n", "0"), ("n", "1.5"), ("n", "-1"), ("on", "maybe"), ("clip", "nan"), ("rate", "inf")] {
            assert!(matches!(Partial::default().set(key, value), Err(SetError::BadValue { .. })), "{key}={value}");
        }
        assert_eq!(Partial::default().set("rat", "1"), Err(SetError::UnknownKey("rat".into())));
        assert!(serde_json::from_value::<Partial>(serde_json::json!({"rat": 1})).is_err());
    }

    #[test]
    fn merge_keeps_the_later_value() {
        let mut a = Partial::default();
        a.set("n", "3").unwrap();
        a.set("on", "false").unwrap();
        let mut b = Partial::default();
        b.set("n", "4").unwrap();
        a.merge(&b);
        assert_eq!((a.n, a.on), (Some(4), Some(false)));
        assert!(!a.is_empty() && Partial::default().is_empty());
    }

    #[test]
    fn a_choice_names_its_values() {
        let b = Bound::Choice(&["pair", "triple"]);
        assert_eq!(b.expected(), "pair or triple");
        let o: crate::preset::Observable = parse_text("observable", "PAIR", &b).unwrap();
        assert_eq!(o.text(), "pair");
        let e = parse_text::<crate::preset::Observable>("observable", "gradient", &b).unwrap_err();
        assert_eq!(e.to_string(), "invalid value \"gradient\" for observable (expected pair or triple)");
    }
}
