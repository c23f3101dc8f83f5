//! Replies on the command channel.
//!
//! The drone answers `ok`, `error` (sometimes with text: `error Not joystick`, `error No valid imu`,
//! `error Motor stop`, `Error. Not valid marker`), bare values (`87`, `801mm`, `83~85C`),
//! `unknown command: X`, and now and then an unsolicited `forced stop`. Any bytes parse to some
//! [`Reply`]; nothing here panics.

use std::fmt;

/// One reply datagram, classified.
#[derive(Debug, Clone, PartialEq)]
pub enum Reply {
    /// `ok` (any case; also `OK, drone will reboot in 3s` style acknowledgements).
    Ok(Option<String>),
    /// `error` with its text, if any.
    Error(Option<String>),
    /// `unknown command: X`, with X.
    UnknownCommand(String),
    /// `forced stop`: sent after `stop`, sometimes late.
    ForcedStop,
    /// `out of range`.
    OutOfRange,
    /// A bare value (reply to a read command).
    Value(String),
    /// Not text at all (e.g. a 0xCC binary packet of the app protocol); its length.
    Binary(usize),
}

impl Reply {
    /// Classifies a datagram. Surrounding white space and `\r\n` are ignored.
    pub fn parse(bytes: &[u8]) -> Reply {
        let Ok(text) = std::str::from_utf8(bytes) else {
            return Reply::Binary(bytes.len());
        };
        let t = text.trim_matches(|c: char| c.is_ascii_whitespace() || c == '\0');
        if t.chars().any(|c| c.is_control()) {
            return Reply::Binary(bytes.len());
        }
        let lower = t.to_ascii_lowercase();
        if lower == "ok" {
            return Reply::Ok(None);
        }
        if let Some(rest) = lower
            .strip_prefix("ok,")
            .or_else(|| lower.strip_prefix("ok "))
        {
            let _ = rest;
            return Reply::Ok(Some(t[3..].trim().to_owned()));
        }
        if lower == "forced stop" {
            return Reply::ForcedStop;
        }
        if lower == "out of range" {
            return Reply::OutOfRange;
        }
        if let Some(rest) = lower.strip_prefix("unknown command") {
            let _ = rest;
            let what = t["unknown command".len()..]
                .trim_start_matches([':', ' '])
                .trim();
            return Reply::UnknownCommand(what.trim_matches('\'').to_owned());
        }
        if lower.starts_with("error") {
            let rest = t[5..].trim_start_matches(['.', ':', ' ']).trim();
            return Reply::Error((!rest.is_empty()).then(|| rest.to_owned()));
        }
        if lower == "false" {
            // Very old firmware said OK/FALSE.
            return Reply::Error(None);
        }
        Reply::Value(t.to_owned())
    }

    /// True for `ok`.
    pub fn is_ok(&self) -> bool {
        matches!(self, Reply::Ok(_))
    }

    /// The leading integer of a value reply: `87` -> 87, `801mm` -> 801, `-3` -> -3, `100.0` -> 100.
    pub fn int(&self) -> Option<i64> {
        let Reply::Value(v) = self else { return None };
        let end = v
            .char_indices()
            .find(|&(i, c)| !(c.is_ascii_digit() || (i == 0 && (c == '-' || c == '+'))))
            .map_or(v.len(), |(i, _)| i);
        v[..end].parse().ok()
    }

    /// A value reply as a number (`100.0`, `-57.14`); finite only.
    pub fn float(&self) -> Option<f64> {
        let Reply::Value(v) = self else { return None };
        v.parse::<f64>().ok().filter(|f| f.is_finite())
    }
}

impl fmt::Display for Reply {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Reply::Ok(None) => f.write_str("ok"),
            Reply::Ok(Some(t)) => write!(f, "ok, {t}"),
            Reply::Error(None) => f.write_str("error"),
            Reply::Error(Some(t)) => write!(f, "error {t}"),
            Reply::UnknownCommand(c) => write!(f, "unknown command: {c}"),
            Reply::ForcedStop => f.write_str("forced stop"),
            Reply::OutOfRange => f.write_str("out of range"),
            Reply::Value(v) => f.write_str(v),
            Reply::Binary(n) => write!(f, "<{n} binary bytes>"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn classifies_real_replies() {
        assert_eq!(Reply::parse(b"ok"), Reply::Ok(None));
        assert_eq!(Reply::parse(b"ok\r\n"), Reply::Ok(None));
        assert_eq!(Reply::parse(b"OK"), Reply::Ok(None));
        assert_eq!(
            Reply::parse(b"OK, drone will reboot in 3s"),
            Reply::Ok(Some("drone will reboot in 3s".into()))
        );
        assert_eq!(Reply::parse(b"error"), Reply::Error(None));
        assert_eq!(
            Reply::parse(b"error Not joystick"),
            Reply::Error(Some("Not joystick".into()))
        );
        assert_eq!(
            Reply::parse(b"error No valid imu\r\n"),
            Reply::Error(Some("No valid imu".into()))
        );
        assert_eq!(
            Reply::parse(b"Error. Not valid marker"),
            Reply::Error(Some("Not valid marker".into()))
        );
        assert_eq!(
            Reply::parse(b"unknown command: setbitrate"),
            Reply::UnknownCommand("setbitrate".into())
        );
        assert_eq!(
            Reply::parse(b"unknown command: 'motoron"),
            Reply::UnknownCommand("motoron".into())
        );
        assert_eq!(Reply::parse(b"forced stop"), Reply::ForcedStop);
        assert_eq!(Reply::parse(b"out of range"), Reply::OutOfRange);
        assert_eq!(Reply::parse(b"87").int(), Some(87));
        assert_eq!(Reply::parse(b"801mm").int(), Some(801));
        assert_eq!(Reply::parse(b"100.0").float(), Some(100.0));
        assert_eq!(Reply::parse(b"-57.14").float(), Some(-57.14));
        assert_eq!(Reply::parse(b"nan").float(), None);
        assert_eq!(Reply::parse(&[0xcc, 0x58, 0x00, 0x7c]), Reply::Binary(4));
    }

    proptest! {
        #[test]
        fn never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
            let r = Reply::parse(&bytes);
            let _ = (r.int(), r.float(), r.to_string());
        }
    }
}
