//! Typed configuration from TOML, validated on load.
//!
//! Every error names the file, the key (as a dotted path) and what is allowed, so a user can fix the file
//! without reading code. Unknown keys are errors: config structs use `#[serde(deny_unknown_fields)]`.

use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {source}")]
    Read {
        file: PathBuf,
        source: std::io::Error,
    },
    #[error("{file}:{line}: TOML syntax: {message}")]
    Syntax {
        file: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{file}: key `{key}`: {message}")]
    Invalid {
        file: PathBuf,
        key: String,
        message: String,
    },
}

impl ConfigError {
    /// The offending key, when the error is about one.
    pub fn key(&self) -> Option<&str> {
        match self {
            ConfigError::Invalid { key, .. } => Some(key),
            _ => None,
        }
    }
}

/// A value that failed validation: which key, and what is allowed.
#[derive(Debug, Clone, PartialEq)]
pub struct Invalid {
    pub key: String,
    pub message: String,
}

impl Invalid {
    pub fn new(key: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            key: key.into(),
            message: message.into(),
        }
    }

    /// Prefixes the key with a parent section (`motor` + `baud` → `motor.baud`).
    pub fn within(mut self, parent: &str) -> Self {
        self.key = if self.key.is_empty() {
            parent.to_string()
        } else {
            format!("{parent}.{}", self.key)
        };
        self
    }
}

/// Checks run after parsing: ranges, relations between keys.
pub trait Validate {
    fn validate(&self) -> Result<(), Invalid>;
}

/// `lo <= v <= hi` and finite, else an error naming the range.
pub fn in_range(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), Invalid> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(Invalid::new(
            key,
            format!("{v} is out of range: allowed {lo} to {hi}"),
        ))
    }
}

/// Integer form of `in_range`.
pub fn in_range_u(key: &str, v: u64, lo: u64, hi: u64) -> Result<(), Invalid> {
    if v >= lo && v <= hi {
        Ok(())
    } else {
        Err(Invalid::new(
            key,
            format!("{v} is out of range: allowed {lo} to {hi}"),
        ))
    }
}

/// Parses and validates `text`; `file` is only used in messages.
pub fn parse<T: DeserializeOwned + Validate>(text: &str, file: &Path) -> Result<T, ConfigError> {
    let de = toml::Deserializer::parse(text).map_err(|e| syntax(text, file, &e))?;
    let value: T = serde_path_to_error::deserialize(de).map_err(|e| {
        let key = e.path().to_string();
        let inner = e.into_inner();
        if key.is_empty() || key == "." {
            // Errors at the top level (e.g. an unknown top-level key) carry the key in the message.
            let message = inner.message().to_string();
            ConfigError::Invalid {
                file: file.to_path_buf(),
                key: unknown_key(&message).unwrap_or_else(|| "(top level)".into()),
                message,
            }
        } else {
            ConfigError::Invalid {
                file: file.to_path_buf(),
                key,
                message: inner.message().to_string(),
            }
        }
    })?;
    value.validate().map_err(|inv| ConfigError::Invalid {
        file: file.to_path_buf(),
        key: inv.key,
        message: inv.message,
    })?;
    Ok(value)
}

/// Reads, parses and validates a config file.
pub fn load<T: DeserializeOwned + Validate>(file: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(file).map_err(|source| ConfigError::Read {
        file: file.to_path_buf(),
        source,
    })?;
    parse(&text, file)
}

fn syntax(text: &str, file: &Path, e: &toml::de::Error) -> ConfigError {
    let line = e
        .span()
        .map(|s| text[..s.start.min(text.len())].lines().count().max(1))
        .unwrap_or(0);
    ConfigError::Syntax {
        file: file.to_path_buf(),
        line,
        message: e.message().to_string(),
    }
}

/// serde's "unknown field `x`, expected ..." → `x`.
fn unknown_key(message: &str) -> Option<String> {
    let rest = message.strip_prefix("unknown field `")?;
    Some(rest[..rest.find('`')?].to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Servo {
        bandwidth_hz: f64,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Demo {
        rate_hz: f64,
        servo: Servo,
    }

    impl Validate for Demo {
        fn validate(&self) -> Result<(), Invalid> {
            in_range("rate_hz", self.rate_hz, 1.0, 512.0)?;
            in_range("bandwidth_hz", self.servo.bandwidth_hz, 0.1, 100.0)
                .map_err(|e| e.within("servo"))
        }
    }

    fn f() -> &'static Path {
        Path::new("config/demo.toml")
    }

    #[test]
    fn good_config_loads() {
        let d: Demo = parse("rate_hz = 60\n[servo]\nbandwidth_hz = 8\n", f()).unwrap();
        assert_eq!(d.rate_hz, 60.0);
    }

    #[test]
    fn unknown_nested_key_names_file_and_key() {
        let e = parse::<Demo>("rate_hz = 60\n[servo]\nbandwith_hz = 8\n", f()).unwrap_err();
        let s = e.to_string();
        assert!(s.contains("config/demo.toml"), "{s}");
        assert!(s.contains("bandwith_hz"), "{s}");
        assert!(s.contains("bandwidth_hz"), "lists what is allowed: {s}");
    }

    #[test]
    fn unknown_top_level_key_is_named() {
        let e =
            parse::<Demo>("rate_hz = 60\nrate = 3\n[servo]\nbandwidth_hz = 8\n", f()).unwrap_err();
        assert_eq!(e.key(), Some("rate"), "{e}");
    }

    #[test]
    fn out_of_range_names_key_and_range() {
        let e = parse::<Demo>("rate_hz = 60\n[servo]\nbandwidth_hz = 500\n", f()).unwrap_err();
        assert_eq!(e.key(), Some("servo.bandwidth_hz"));
        assert!(e.to_string().contains("allowed 0.1 to 100"), "{e}");
    }

    #[test]
    fn wrong_type_names_nested_key() {
        let e = parse::<Demo>("rate_hz = 60\n[servo]\nbandwidth_hz = \"fast\"\n", f()).unwrap_err();
        assert_eq!(e.key(), Some("servo.bandwidth_hz"), "{e}");
    }

    #[test]
    fn nan_is_out_of_range() {
        let e = parse::<Demo>("rate_hz = nan\n[servo]\nbandwidth_hz = 5\n", f()).unwrap_err();
        assert_eq!(e.key(), Some("rate_hz"));
    }

    #[test]
    fn syntax_error_gives_line() {
        let e = parse::<Demo>("rate_hz = 60\n[servo\n", f()).unwrap_err();
        match e {
            ConfigError::Syntax { line, .. } => assert_eq!(line, 2),
            other => panic!("{other}"),
        }
    }

    #[test]
    fn missing_file_is_named() {
        let e = load::<Demo>(Path::new("/nonexistent/gaze.toml")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/gaze.toml"));
    }
}
