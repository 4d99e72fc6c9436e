//! Machine and station names. A machine is named `site/machine` (`site-a/exc-3`): chunks of
//! letters, digits, `-`, `_` and `.` between single slashes, which Zenoh's key expressions take
//! as they are (no wildcard `*`, no `$`, `?` or `#`, no empty chunk). A station's name is one
//! such chunk, since it ends a key expression of the machine's.

use std::fmt;

/// Why a name was refused, in words that point at the offending character.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum NameError {
    #[error("{what} name is empty")]
    Empty { what: &'static str },
    #[error("{what} name `{name}` is longer than {max} characters")]
    TooLong {
        what: &'static str,
        name: String,
        max: usize,
    },
    #[error(
        "{what} name `{name}` has `{ch}` at character {at}: names are letters, digits, `-`, `_` \
         and `.`{slash} (Zenoh key expressions keep `*`, `$`, `?` and `#` for wildcards and \
         selectors)"
    )]
    Character {
        what: &'static str,
        name: String,
        ch: char,
        at: usize,
        slash: &'static str,
    },
    #[error("{what} name `{name}` has an empty part: no leading, trailing or doubled `/`")]
    EmptyChunk { what: &'static str, name: String },
    #[error("machine name `{name}` needs its site first, as `site/machine` (`site-a/exc-3`)")]
    NoSite { name: String },
}

const MAX_LEN: usize = 128;

fn chunk_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.')
}

fn check(what: &'static str, name: &str, slash: bool) -> Result<(), NameError> {
    if name.is_empty() {
        return Err(NameError::Empty { what });
    }
    if name.chars().count() > MAX_LEN {
        return Err(NameError::TooLong {
            what,
            name: name.to_owned(),
            max: MAX_LEN,
        });
    }
    if let Some((at, ch)) = name
        .chars()
        .enumerate()
        .find(|&(_, c)| !(chunk_char(c) || (slash && c == '/')))
    {
        return Err(NameError::Character {
            what,
            name: name.to_owned(),
            ch,
            at: at + 1,
            slash: if slash { " between single `/`" } else { "" },
        });
    }
    if name.split('/').any(str::is_empty) {
        return Err(NameError::EmptyChunk {
            what,
            name: name.to_owned(),
        });
    }
    Ok(())
}

/// A machine's name in the fleet: its site, a slash, and the machine (more chunks may follow).
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize)]
#[serde(transparent)]
pub struct MachineName(String);

impl MachineName {
    pub fn new(name: &str) -> Result<Self, NameError> {
        check("machine", name, true)?;
        if !name.contains('/') {
            return Err(NameError::NoSite {
                name: name.to_owned(),
            });
        }
        Ok(Self(name.to_owned()))
    }

    /// The site: the name's first chunk.
    pub fn site(&self) -> &str {
        self.0.split('/').next().unwrap_or_default()
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for MachineName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl<'de> serde::Deserialize<'de> for MachineName {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        Self::new(&s).map_err(serde::de::Error::custom)
    }
}

/// An operator station's name: one chunk (`centre-1`).
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize)]
#[serde(transparent)]
pub struct StationName(String);

impl StationName {
    pub fn new(name: &str) -> Result<Self, NameError> {
        check("station", name, false)?;
        Ok(Self(name.to_owned()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for StationName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl<'de> serde::Deserialize<'de> for StationName {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        Self::new(&s).map_err(serde::de::Error::custom)
    }
}

/// Checks a camera's name: one chunk, since it ends the key expression of its pictures.
pub fn check_camera(name: &str) -> Result<(), NameError> {
    check("camera", name, false)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn site_and_machine_names_are_taken() {
        let m = MachineName::new("site-a/exc-3").unwrap();
        assert_eq!(m.site(), "site-a");
        assert_eq!(m.to_string(), "site-a/exc-3");
        assert!(MachineName::new("north_yard/crane.2/left").is_ok());
        assert!(StationName::new("centre-1").is_ok());
    }

    #[test]
    fn what_key_expressions_forbid_is_named() {
        for (bad, ch) in [
            ("site-a/exc*", '*'),
            ("site-a/exc$3", '$'),
            ("site-a/exc?3", '?'),
            ("site-a/exc#3", '#'),
            ("site a/exc", ' '),
            ("site-a/ëxc", 'ë'),
        ] {
            let e = MachineName::new(bad).unwrap_err();
            assert!(
                matches!(e, NameError::Character { ch: c, .. } if c == ch),
                "{bad}: {e}"
            );
            assert!(e.to_string().contains(&format!("`{ch}`")), "{e}");
        }
        for bad in ["/site-a/exc", "site-a/exc/", "site-a//exc"] {
            assert!(matches!(
                MachineName::new(bad),
                Err(NameError::EmptyChunk { .. })
            ));
        }
        assert!(matches!(
            MachineName::new("exc-3"),
            Err(NameError::NoSite { .. })
        ));
        assert!(matches!(MachineName::new(""), Err(NameError::Empty { .. })));
        assert!(matches!(
            MachineName::new(&"a/".repeat(80)),
            Err(NameError::TooLong { .. })
        ));
        assert!(matches!(
            check_camera("cab*"),
            Err(NameError::Character { ch: '*', .. })
        ));
        assert!(matches!(
            StationName::new("centre/1"),
            Err(NameError::Character { ch: '/', .. })
        ));
    }

    #[test]
    fn a_bad_name_in_a_file_fails_its_parse() {
        let e = serde_json::from_str::<MachineName>("\"site-a/**\"").unwrap_err();
        assert!(e.to_string().contains("`*`"), "{e}");
    }
}
