//! Deserialisers for request fields: names in any case through the core's
//! `FromStr` (whose messages name the bad value and what is allowed), and
//! integers that JSON may also write as integral floats (`805649.0` is an
//! integer to JSON Schema, so it must be one here too).

use std::fmt;
use std::str::FromStr;

use serde::de::{self, Deserializer, Visitor};
use serde::Deserialize;

/// A name parsed by its `FromStr`, in any case.
pub fn any_case<'de, D, T>(d: D) -> Result<T, D::Error>
where
    D: Deserializer<'de>,
    T: FromStr,
    T::Err: fmt::Display,
{
    let s = String::deserialize(d)?;
    s.parse().map_err(de::Error::custom)
}

/// An optional name parsed by its `FromStr`; `null` is absent.
pub fn opt_any_case<'de, D, T>(d: D) -> Result<Option<T>, D::Error>
where
    D: Deserializer<'de>,
    T: FromStr,
    T::Err: fmt::Display,
{
    match Option::<String>::deserialize(d)? {
        None => Ok(None),
        Some(s) => s.parse().map(Some).map_err(de::Error::custom),
    }
}

struct IntVisitor;

impl Visitor<'_> for IntVisitor {
    type Value = i64;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("an integer")
    }
    fn visit_i64<E: de::Error>(self, v: i64) -> Result<i64, E> {
        Ok(v)
    }
    fn visit_u64<E: de::Error>(self, v: u64) -> Result<i64, E> {
        // Larger than any limit: saturate, so the range check names it.
        Ok(i64::try_from(v).unwrap_or(i64::MAX))
    }
    fn visit_f64<E: de::Error>(self, v: f64) -> Result<i64, E> {
        if v.is_finite() && v.fract() == 0.0 {
            Ok(v.clamp(i64::MIN as f64, i64::MAX as f64) as i64)
        } else {
            Err(E::custom(format!("{v} is not an integer")))
        }
    }
}

/// An integer (range checks come later, with the field's name).
pub fn int<'de, D: Deserializer<'de>>(d: D) -> Result<i64, D::Error> {
    d.deserialize_any(IntVisitor)
}

/// An optional integer; `null` is absent.
pub fn opt_int<'de, D: Deserializer<'de>>(d: D) -> Result<Option<i64>, D::Error> {
    struct OptVisitor;
    impl<'de> Visitor<'de> for OptVisitor {
        type Value = Option<i64>;
        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("an integer or null")
        }
        fn visit_none<E: de::Error>(self) -> Result<Self::Value, E> {
            Ok(None)
        }
        fn visit_unit<E: de::Error>(self) -> Result<Self::Value, E> {
            Ok(None)
        }
        fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
            int(d).map(Some)
        }
    }
    d.deserialize_option(OptVisitor)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Deserialize)]
    struct T {
        #[serde(deserialize_with = "int")]
        n: i64,
        #[serde(default, deserialize_with = "opt_int")]
        m: Option<i64>,
    }

    #[test]
    fn integral_floats_are_integers_and_others_are_named() {
        let t: T = serde_json::from_str(r#"{"n": 805649.0, "m": null}"#).unwrap();
        assert_eq!((t.n, t.m), (805649, None));
        let t: T = serde_json::from_str(r#"{"n": 18446744073709551615, "m": 3}"#).unwrap();
        assert_eq!((t.n, t.m), (i64::MAX, Some(3)));
        let e = serde_json::from_str::<T>(r#"{"n": 1.5}"#).unwrap_err().to_string();
        assert!(e.contains("1.5 is not an integer"), "{e}");
        assert!(serde_json::from_str::<T>(r#"{"n": "2"}"#).is_err());
    }
}
