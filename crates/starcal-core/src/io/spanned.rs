//! TOML files read through serde into typed structs whose values carry their place in the text
//! ([`toml::Spanned`]), so that every message names the line of the value it is about: a type
//! error from the deserializer (a string where a number goes) by the span toml gives it, a value
//! out of its range by the span of the value.

use super::input_err;
use crate::Error;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Deserializer};
use std::string::{String, ToString};
use toml::Spanned;

/// The 1-based line of byte `offset` of `text`.
pub(crate) fn line_at(text: &str, offset: usize) -> usize {
    let end = offset.min(text.len());
    text.get(..end).map_or(0, |t| t.matches('\n').count()) + 1
}

/// The 1-based line of a spanned value.
pub(crate) fn line_of<T>(text: &str, v: &Spanned<T>) -> usize {
    line_at(text, v.span().start)
}

/// The key written at the start of line `line` (`key = ...`), the field a message names; empty
/// when the line holds no `key =` (a table header, an element of a multi-line array).
fn key_on_line(text: &str, line: usize) -> String {
    let l = text.lines().nth(line.saturating_sub(1)).unwrap_or("");
    match l.split_once('=') {
        Some((k, _)) => {
            let k = k.trim().trim_matches('"');
            if !k.is_empty()
                && k.chars()
                    .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
            {
                k.to_string()
            } else {
                String::new()
            }
        }
        None => String::new(),
    }
}

/// `text` (the file `name`) deserialized as a `T`: a syntax error, or a value of the wrong type,
/// is an [`Error::Input`] on its line, naming the key written there.
pub(crate) fn parse<T: DeserializeOwned>(text: &str, name: &str) -> Result<T, Error> {
    toml::from_str(text).map_err(|e: toml::de::Error| {
        let line = e.span().map_or(0, |s| line_at(text, s.start));
        let field = if line > 0 {
            key_on_line(text, line)
        } else {
            String::new()
        };
        input_err(name, line, &field, e.message().to_string())
    })
}

/// The value of `v` (key `key` of the file `name`, whose text is `text`) when it is finite;
/// not finite, an error on its line.
pub(crate) fn finite(
    text: &str,
    name: &str,
    key: &str,
    v: Option<&Spanned<Number>>,
) -> Result<Option<f64>, Error> {
    match v {
        None => Ok(None),
        Some(x) if x.get_ref().0.is_finite() => Ok(Some(x.get_ref().0)),
        Some(x) => Err(input_err(name, line_of(text, x), key, "must be finite")),
    }
}

/// A number of a TOML file: a float, or an integer (exact below 2^53), finite or not (the
/// caller says which it accepts); anything else is a type error that says "expected a number".
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Number(pub(crate) f64);

impl<'de> Deserialize<'de> for Number {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = Number;
            fn expecting(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                f.write_str("a number")
            }
            fn visit_f64<E>(self, v: f64) -> Result<Number, E> {
                Ok(Number(v))
            }
            fn visit_i64<E>(self, v: i64) -> Result<Number, E> {
                Ok(Number(v as f64))
            }
            fn visit_u64<E>(self, v: u64) -> Result<Number, E> {
                Ok(Number(v as f64))
            }
        }
        d.deserialize_any(V)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Deserialize)]
    struct T {
        a: Option<Spanned<Number>>,
        #[serde(rename = "b")]
        _b: Option<Spanned<String>>,
    }

    #[test]
    fn values_know_their_line_and_type_errors_name_line_and_key() {
        let text = "# c\na = 3\nb = \"x\"\n";
        let t: T = parse(text, "f.toml").unwrap();
        let a = t.a.unwrap();
        assert_eq!(a.get_ref().0, 3.0);
        assert_eq!(line_of(text, &a), 2);
        let e = parse::<T>("# c\n\na = \"three\"\n", "f.toml").unwrap_err();
        match e {
            Error::Input {
                line,
                field,
                message,
                ..
            } => {
                assert_eq!((line, field.as_str()), (3, "a"));
                assert!(message.contains("expected a number"), "{message}");
            }
            other => panic!("{other:?}"),
        }
        let e = parse::<T>("a = [1,\n", "f.toml").unwrap_err();
        assert!(matches!(e, Error::Input { line: 1 | 2, .. }), "{e:?}");
        assert_eq!(key_on_line("x = 1\n[t]\n", 2), "");
    }
}
