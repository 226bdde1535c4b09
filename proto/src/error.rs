use thiserror::Error;

/// A rejected configuration value: names the key, what was given, and what is accepted.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ConfigError {
    #[error("{key} = {value} is out of range; accepted: {accepted}")]
    OutOfRange { key: String, value: String, accepted: String },
    #[error("{key}: {reason}")]
    Invalid { key: String, reason: String },
}

impl ConfigError {
    pub fn out_of_range(key: impl Into<String>, value: impl ToString, accepted: impl Into<String>) -> Self {
        ConfigError::OutOfRange { key: key.into(), value: compact(value.to_string()), accepted: accepted.into() }
    }

    /// The same error with its key inside the section `section` (e.g. `sim` + `rf.seed`).
    pub fn within(self, section: &str) -> Self {
        match self {
            ConfigError::OutOfRange { key, value, accepted } => {
                ConfigError::OutOfRange { key: format!("{section}.{key}"), value, accepted }
            }
            ConfigError::Invalid { key, reason } => ConfigError::Invalid { key: format!("{section}.{key}"), reason },
        }
    }

    pub fn invalid(key: impl Into<String>, reason: impl Into<String>) -> Self {
        ConfigError::Invalid { key: key.into(), reason: reason.into() }
    }
}

/// Checks `lo <= value <= hi` and names `key` and the range when it is not.
pub fn check_range<T: PartialOrd + std::fmt::Display + Copy>(
    key: &str,
    value: T,
    lo: T,
    hi: T,
    unit: &str,
) -> Result<(), ConfigError> {
    // `!(a <= b)` rather than `a > b` so that NaN is rejected too.
    if !(value >= lo && value <= hi) {
        let unit = if unit.is_empty() { String::new() } else { format!(" {unit}") };
        let (lo, hi) = (compact(lo.to_string()), compact(hi.to_string()));
        let accepted = if lo == hi { format!("only {lo}{unit}") } else { format!("{lo} to {hi}{unit}") };
        return Err(ConfigError::out_of_range(key, value, accepted));
    }
    Ok(())
}

/// A number as a person reads it: six significant digits at most (`33.6681`, `1e300`, not
/// three hundred digits or a float's last bits), a whole number of up to 20 digits exact; other
/// text as it is.
fn compact(text: String) -> String {
    let whole = text.bytes().all(|b| b.is_ascii_digit() || b == b'-');
    if text.len() <= 10 || (whole && text.len() <= 20) {
        return text;
    }
    let Ok(number) = text.parse::<f64>() else { return text };
    if !number.is_finite() || number == 0.0 {
        return text;
    }
    let trim = |digits: String| {
        if digits.contains('.') {
            digits.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            digits
        }
    };
    let magnitude = number.abs();
    if (1e-4..1e7).contains(&magnitude) {
        let decimals = (5 - magnitude.log10().floor() as i32).max(0) as usize;
        trim(format!("{number:.decimals$}"))
    } else {
        let short = format!("{number:.5e}");
        let (mantissa, exponent) = short.split_once('e').expect("exponent form");
        format!("{}e{exponent}", trim(mantissa.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn huge_numbers_are_written_compactly_and_ordinary_ones_as_they_are() {
        let e = check_range("grid.range_max_m", 1e300, 0.0, 33.6, "m").unwrap_err().to_string();
        assert_eq!(e, "grid.range_max_m = 1e300 is out of range; accepted: 0 to 33.6 m");
        let e = check_range("k", 123456789012345678901234.5, 0.0, 1.0, "").unwrap_err().to_string();
        assert!(e.contains("k = 1.23457e23 is"), "{e}");
        assert_eq!(compact("276".into()), "276");
        assert_eq!(compact("33.66810000000001".into()), "33.6681");
        assert_eq!(compact("18446744073709551615".into()), "18446744073709551615");
        assert_eq!(compact("0.000012345678901".into()), "1.23457e-5");
        assert_eq!(compact("a long value that is not a number".into()), "a long value that is not a number");
    }

    #[test]
    fn a_cyclic_prefix_of_zero_is_blamed_on_itself_not_on_the_range() {
        let numerology = crate::numerology::OfdmNumerology { cyclic_prefix: 0, ..Default::default() };
        let e = numerology.validate().unwrap_err().to_string();
        assert!(e.starts_with("numerology.cyclic_prefix = 0 is out of range; accepted: 1 to"), "{e}");
        assert!(e.contains("unambiguous range"), "{e}");
    }
}
