//! Source locations and parse errors for pbrt-v4 scene files.

use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Where a token, directive or parameter came from, so that every error and warning can
/// point the user at `file:line:column`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Loc {
    /// The file, as the user (or an `Include`) named it.
    pub file: Arc<Path>,
    /// 1-based line number.
    pub line: u32,
    /// 1-based column number (in bytes).
    pub col: u32,
}

impl Loc {
    /// A location for things that do not come from a file (defaults, command-line overrides).
    pub fn none() -> Loc {
        Loc {
            file: Arc::from(Path::new("<none>")),
            line: 0,
            col: 0,
        }
    }
}

impl Loc {
    /// The location of a whole file (for problems that belong to no line of it).
    pub fn file(path: &Path) -> Loc {
        Loc {
            file: Arc::from(path),
            line: 0,
            col: 0,
        }
    }
}

impl fmt::Display for Loc {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line == 0 {
            write!(f, "{}", self.file.display())
        } else {
            write!(f, "{}:{}:{}", self.file.display(), self.line, self.col)
        }
    }
}

fn io_message(loc: &Loc, path: &Path, source: &std::io::Error) -> String {
    if loc.line == 0 {
        format!("cannot read '{}': {source}", path.display())
    } else {
        format!("{loc}: cannot read '{}': {source}", path.display())
    }
}

/// Everything that can go wrong while reading a pbrt-v4 scene description (syntax and
/// structure). Each variant carries the location it refers to.
#[derive(Debug, thiserror::Error)]
pub enum ParseError {
    /// A file could not be read (the scene itself or an `Include`d file).
    #[error("{}", io_message(loc, path, source))]
    Io {
        /// Where the file was referenced from.
        loc: Loc,
        /// The file that could not be read.
        path: PathBuf,
        #[source]
        /// The underlying error.
        source: std::io::Error,
    },
    /// The input is not valid pbrt-v4 syntax.
    #[error("{loc}: {msg}")]
    Syntax {
        /// Where the problem is.
        loc: Loc,
        /// What is wrong.
        msg: String,
    },
}

impl ParseError {
    /// The location the error refers to.
    pub fn loc(&self) -> &Loc {
        match self {
            ParseError::Io { loc, .. } | ParseError::Syntax { loc, .. } => loc,
        }
    }
}

/// Shorthand for a syntax error at `loc`.
pub fn syntax(loc: &Loc, msg: impl Into<String>) -> ParseError {
    ParseError::Syntax {
        loc: loc.clone(),
        msg: msg.into(),
    }
}
