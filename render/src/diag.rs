//! Warnings collected while loading a scene: anything the renderer does not support or
//! ignores is reported once per kind, with the location of its first occurrence, so the
//! picture never changes without the user being told.

use crate::parse::Loc;
use std::collections::HashMap;
use std::fmt;

/// One kind of warning, with its first location and how often it occurred.
#[derive(Clone, Debug)]
pub struct Warning {
    /// What the warnings of this kind are about (used to merge repeats).
    pub key: String,
    /// Where it occurred first.
    pub loc: Loc,
    /// The message of the first occurrence.
    pub msg: String,
    /// How many times this kind occurred.
    pub count: usize,
}

impl fmt::Display for Warning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.loc, self.msg)?;
        if self.count > 1 {
            write!(f, " (and {} more like this)", self.count - 1)?;
        }
        Ok(())
    }
}

/// The collector of warnings for one scene load.
#[derive(Debug, Default)]
pub struct Diagnostics {
    warnings: Vec<Warning>,
    index: HashMap<String, usize>,
}

impl Diagnostics {
    /// Record a warning of kind `key`. Only the first of a kind keeps its message and
    /// location; later ones are counted.
    pub fn warn(&mut self, key: impl Into<String>, loc: &Loc, msg: impl Into<String>) {
        let key = key.into();
        if let Some(&i) = self.index.get(&key) {
            self.warnings[i].count += 1;
            return;
        }
        self.index.insert(key.clone(), self.warnings.len());
        self.warnings.push(Warning {
            key,
            loc: loc.clone(),
            msg: msg.into(),
            count: 1,
        });
    }

    /// The warnings, one per kind, in the order they first occurred.
    pub fn warnings(&self) -> &[Warning] {
        &self.warnings
    }

    /// Whether a warning of this kind was recorded.
    pub fn has(&self, key: &str) -> bool {
        self.index.contains_key(key)
    }
}
