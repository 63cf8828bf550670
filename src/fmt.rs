//! Numbers as dilatant writes them, in files and in messages.

/// Significant digits of the numbers in the CSV files.
pub const DIGITS: usize = 10;

/// A number as written: rounded to [`DIGITS`] significant digits, in plain
/// decimal notation between 1e-4 and 1e7 and in exponent notation outside
/// (`5.279999999999999e-3` is written `0.00528`).
pub fn number(v: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    if v == 0.0 {
        return "0".into();
    }
    // One correctly rounded conversion, then the digits are laid out.
    let sci = format!("{v:.prec$e}", prec = DIGITS - 1);
    let (mantissa, exp) = sci.split_once('e').expect("exponent notation");
    let exp: i32 = exp.parse().expect("an integer exponent");
    let (sign, mantissa) = match mantissa.strip_prefix('-') {
        Some(m) => ("-", m),
        None => ("", mantissa),
    };
    let digits: String = mantissa.chars().filter(|c| *c != '.').collect();
    let digits = digits.trim_end_matches('0');
    let digits = if digits.is_empty() { "0" } else { digits };
    if !(-4..7).contains(&exp) {
        let (first, rest) = digits.split_at(1);
        let point = if rest.is_empty() { "" } else { "." };
        return format!("{sign}{first}{point}{rest}e{exp}");
    }
    let mut out = String::from(sign);
    if exp < 0 {
        out.push_str("0.");
        out.extend(std::iter::repeat_n('0', (-exp - 1) as usize));
        out.push_str(digits);
    } else {
        let int_len = exp as usize + 1;
        if digits.len() <= int_len {
            out.push_str(digits);
            out.extend(std::iter::repeat_n('0', int_len - digits.len()));
        } else {
            out.push_str(&digits[..int_len]);
            out.push('.');
            out.push_str(&digits[int_len..]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_rounded_decimals() {
        assert_eq!(number(5.279999999999999e-3), "0.00528");
        assert_eq!(number(0.15000000000000002), "0.15");
        assert_eq!(number(600.0), "600");
        assert_eq!(number(0.0), "0");
        assert_eq!(number(-3.1234567890123e-7), "-3.123456789e-7");
        assert_eq!(number(1.5e9), "1.5e9");
        assert_eq!(number(f64::NAN), "NaN");
        assert_eq!(number(123.456), "123.456");
        assert_eq!(number(-0.000123), "-0.000123");
        assert_eq!(number(9_999_999.999), "9999999.999");
        assert_eq!(number(9_999_999.999_9), "1e7");
        assert_eq!(number(99_999_999_999.0), "1e11");
        assert_eq!(number(1e-5), "1e-5");
        // The written value reads back as the rounded number.
        for v in [0.1 + 0.2, 1.0 / 3.0, -2.0 / 7.0 * 1e-6, 12345.678901234] {
            let back: f64 = number(v).parse().unwrap();
            assert!(((back - v) / v).abs() < 1e-9, "{v} -> {}", number(v));
        }
    }
}
