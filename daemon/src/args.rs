//! Command-line values both binaries parse alike. Their arguments set
//! `allow_negative_numbers`, so that `--frames -1` reaches the range check and its message
//! instead of being taken for an unknown flag.

use std::ops::RangeInclusive;

/// A whole number within `range`, or a message naming the accepted range.
pub fn integer<T: TryFrom<i128>>(text: &str, range: RangeInclusive<i128>) -> Result<T, String> {
    let accepted = || format!("accepted: {} to {}", range.start(), range.end());
    let value: i128 = text.trim().parse().map_err(|_| format!("not a whole number ({})", accepted()))?;
    if !range.contains(&value) {
        return Err(format!("out of range ({})", accepted()));
    }
    T::try_from(value).map_err(|_| format!("out of range ({})", accepted()))
}

#[cfg(test)]
mod tests {
    use super::integer;

    #[test]
    fn a_negative_or_foreign_value_names_the_accepted_range() {
        assert_eq!(integer::<u64>("-1", 1..=10), Err("out of range (accepted: 1 to 10)".to_string()));
        assert_eq!(integer::<u64>("x", 1..=10), Err("not a whole number (accepted: 1 to 10)".to_string()));
        assert_eq!(integer::<u32>("10", 1..=10), Ok(10));
        assert_eq!(integer::<u64>(&u64::MAX.to_string(), 1..=u64::MAX as i128), Ok(u64::MAX));
    }
}
