//! A number refused by a check, naming the field at fault: the one error
//! that every configuration and model check returns for a value outside its
//! range (a geodetic point, a camera, a GNSS model, an airframe, the
//! guidance tuning), and the check that makes it. Callers wrap it in their
//! own error where a value is not the only thing that can be wrong.

use std::borrow::Cow;

use thiserror::Error;

/// `field` must be `what`, and was `value`.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{field} must be {what}, got {value}")]
pub struct OutOfRange {
    /// The field as the user writes it (a configuration key, a file field).
    pub field: Cow<'static, str>,
    /// What it must be, as the message ends: "between -90 and 90 degrees".
    pub what: &'static str,
    pub value: f64,
}

impl OutOfRange {
    pub fn new(field: impl Into<Cow<'static, str>>, what: &'static str, value: f64) -> Self {
        OutOfRange {
            field: field.into(),
            what,
            value,
        }
    }

    /// `Ok` when `ok` holds, else the error naming `field`.
    pub fn check(
        field: impl Into<Cow<'static, str>>,
        ok: bool,
        what: &'static str,
        value: f64,
    ) -> Result<(), OutOfRange> {
        if ok {
            Ok(())
        } else {
            Err(OutOfRange::new(field, what, value))
        }
    }

    /// The same refusal with its field named inside `section`: `rate_hz`
    /// of `gnss` is `gnss.rate_hz`.
    pub fn within(self, section: &str) -> Self {
        OutOfRange {
            field: format!("{section}.{}", self.field).into(),
            ..self
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_the_field_what_it_must_be_and_the_value() {
        let e = OutOfRange::check("rate_hz", false, "between 1 and 100 Hz", 500.0).unwrap_err();
        assert_eq!(
            e.to_string(),
            "rate_hz must be between 1 and 100 Hz, got 500"
        );
        assert_eq!(
            e.within("gnss").to_string(),
            "gnss.rate_hz must be between 1 and 100 Hz, got 500"
        );
        assert_eq!(
            OutOfRange::check("rate_hz", true, "anything", f64::NAN),
            Ok(())
        );
    }
}
