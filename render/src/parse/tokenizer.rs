//! The pbrt-v4 tokenizer: splits a scene file into directives, strings, numbers and
//! brackets, tracking line and column for error messages.

use super::loc::{Loc, ParseError, syntax};
use std::path::Path;
use std::sync::Arc;

/// One lexical token of a pbrt-v4 file.
#[derive(Clone, Debug, PartialEq)]
pub enum Tok {
    /// A bare word: a directive name, or `true`/`false`.
    Ident(String),
    /// A quoted string, escapes resolved.
    Str(String),
    /// A number.
    Num(f64),
    /// `[`
    Open,
    /// `]`
    Close,
}

impl Tok {
    /// A short description for error messages ("the string \"x\"", "a number", ...).
    pub fn describe(&self) -> String {
        match self {
            Tok::Ident(s) => format!("'{s}'"),
            Tok::Str(s) => format!("the string \"{s}\""),
            Tok::Num(n) => format!("the number {n}"),
            Tok::Open => "'['".to_string(),
            Tok::Close => "']'".to_string(),
        }
    }
}

/// A tokenizer over one file's bytes. Files are read whole (and gunzipped) up front:
/// scene files are at most a few hundred MB and a byte slice scanner is the fastest way
/// to get through large inline meshes.
pub struct Tokenizer {
    file: Arc<Path>,
    data: Vec<u8>,
    pos: usize,
    line: u32,
    line_start: usize,
    peeked: Option<(Tok, Loc)>,
}

impl Tokenizer {
    /// Tokenize `data`, reporting locations in `file`.
    pub fn new(file: Arc<Path>, data: Vec<u8>) -> Tokenizer {
        Tokenizer {
            file,
            data,
            pos: 0,
            line: 1,
            line_start: 0,
            peeked: None,
        }
    }

    /// The file this tokenizer reads.
    pub fn file(&self) -> &Arc<Path> {
        &self.file
    }

    fn loc_here(&self) -> Loc {
        Loc {
            file: self.file.clone(),
            line: self.line,
            col: (self.pos - self.line_start) as u32 + 1,
        }
    }

    /// Look at the next token without consuming it.
    pub fn peek(&mut self) -> Result<Option<&(Tok, Loc)>, ParseError> {
        if self.peeked.is_none() {
            self.peeked = self.scan()?;
        }
        Ok(self.peeked.as_ref())
    }

    /// Consume and return the next token, or `None` at the end of the file.
    pub fn next_token(&mut self) -> Result<Option<(Tok, Loc)>, ParseError> {
        if let Some(t) = self.peeked.take() {
            return Ok(Some(t));
        }
        self.scan()
    }

    fn skip_space_and_comments(&mut self) {
        while self.pos < self.data.len() {
            let c = self.data[self.pos];
            match c {
                b'\n' => {
                    self.pos += 1;
                    self.line += 1;
                    self.line_start = self.pos;
                }
                b' ' | b'\t' | b'\r' | 0x0c => self.pos += 1,
                b'#' => {
                    while self.pos < self.data.len() && self.data[self.pos] != b'\n' {
                        self.pos += 1;
                    }
                }
                _ => break,
            }
        }
    }

    fn scan(&mut self) -> Result<Option<(Tok, Loc)>, ParseError> {
        self.skip_space_and_comments();
        if self.pos >= self.data.len() {
            return Ok(None);
        }
        let loc = self.loc_here();
        let c = self.data[self.pos];
        let tok = match c {
            b'[' => {
                self.pos += 1;
                Tok::Open
            }
            b']' => {
                self.pos += 1;
                Tok::Close
            }
            b'"' => self.scan_string(&loc)?,
            b'0'..=b'9' | b'-' | b'+' | b'.' => {
                let start = self.pos;
                while self.pos < self.data.len() {
                    match self.data[self.pos] {
                        b'0'..=b'9' | b'-' | b'+' | b'.' | b'e' | b'E' => self.pos += 1,
                        _ => break,
                    }
                }
                let text = &self.data[start..self.pos];
                // Only ASCII bytes were accepted above, so this cannot fail.
                let text = std::str::from_utf8(text).unwrap_or("");
                match fast_float(text) {
                    Some(v) => Tok::Num(v),
                    None => return Err(syntax(&loc, format!("malformed number '{text}'"))),
                }
            }
            c if c.is_ascii_alphabetic() || c == b'_' => {
                let start = self.pos;
                while self.pos < self.data.len() {
                    let c = self.data[self.pos];
                    if c.is_ascii_alphanumeric() || c == b'_' {
                        self.pos += 1;
                    } else {
                        break;
                    }
                }
                let text = std::str::from_utf8(&self.data[start..self.pos]).unwrap_or("");
                Tok::Ident(text.to_string())
            }
            other => {
                let shown = if other.is_ascii_graphic() {
                    format!("'{}'", other as char)
                } else {
                    format!("byte 0x{other:02x}")
                };
                return Err(syntax(&loc, format!("unexpected character {shown}")));
            }
        };
        Ok(Some((tok, loc)))
    }

    fn scan_string(&mut self, loc: &Loc) -> Result<Tok, ParseError> {
        self.pos += 1; // opening quote
        let mut out = Vec::new();
        loop {
            if self.pos >= self.data.len() {
                return Err(syntax(loc, "unterminated string (missing closing '\"')"));
            }
            let c = self.data[self.pos];
            self.pos += 1;
            match c {
                b'"' => break,
                b'\n' => {
                    return Err(syntax(
                        loc,
                        "newline inside a string (missing closing '\"'?)",
                    ));
                }
                b'\\' => {
                    if self.pos >= self.data.len() {
                        return Err(syntax(loc, "unterminated string (missing closing '\"')"));
                    }
                    let e = self.data[self.pos];
                    self.pos += 1;
                    out.push(match e {
                        b'n' => b'\n',
                        b't' => b'\t',
                        b'r' => b'\r',
                        b'b' => 8,
                        b'f' => 12,
                        b'\\' => b'\\',
                        b'\'' => b'\'',
                        b'"' => b'"',
                        other => {
                            return Err(syntax(
                                loc,
                                format!("unknown escape sequence '\\{}' in string", other as char),
                            ));
                        }
                    });
                }
                c => out.push(c),
            }
        }
        match String::from_utf8(out) {
            Ok(s) => Ok(Tok::Str(s)),
            Err(_) => Err(syntax(loc, "string is not valid UTF-8")),
        }
    }
}

/// Parse a number token. Integers (the common case in index lists) take a fast path.
fn fast_float(text: &str) -> Option<f64> {
    let b = text.as_bytes();
    let (neg, digits) = match b.first() {
        Some(b'-') => (true, &b[1..]),
        Some(b'+') => (false, &b[1..]),
        _ => (false, b),
    };
    if !digits.is_empty() && digits.len() < 16 && digits.iter().all(u8::is_ascii_digit) {
        let mut v: u64 = 0;
        for &d in digits {
            v = v * 10 + (d - b'0') as u64;
        }
        let v = v as f64;
        return Some(if neg { -v } else { v });
    }
    text.parse::<f64>().ok().filter(|v| v.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn toks(s: &str) -> Result<Vec<(Tok, u32, u32)>, ParseError> {
        let mut t = Tokenizer::new(Arc::from(Path::new("t.pbrt")), s.as_bytes().to_vec());
        let mut out = Vec::new();
        while let Some((tok, loc)) = t.next_token()? {
            out.push((tok, loc.line, loc.col));
        }
        Ok(out)
    }

    #[test]
    fn tokens_and_locations() {
        let v = toks("Shape \"sphere\" # comment\n  \"float radius\" [ 2.5 -1e2 .5 7 ]\n").unwrap();
        assert_eq!(v[0], (Tok::Ident("Shape".into()), 1, 1));
        assert_eq!(v[1], (Tok::Str("sphere".into()), 1, 7));
        assert_eq!(v[2], (Tok::Str("float radius".into()), 2, 3));
        assert_eq!(v[3], (Tok::Open, 2, 18));
        assert_eq!(v[4].0, Tok::Num(2.5));
        assert_eq!(v[5].0, Tok::Num(-100.0));
        assert_eq!(v[6].0, Tok::Num(0.5));
        assert_eq!(v[7].0, Tok::Num(7.0));
        assert_eq!(v[8].0, Tok::Close);
        assert_eq!(v.len(), 9);
    }

    #[test]
    fn string_escapes() {
        let v = toks(r#""a\"b\\c\n""#).unwrap();
        assert_eq!(v[0].0, Tok::Str("a\"b\\c\n".into()));
    }

    #[test]
    fn errors_have_locations() {
        let e = toks("Shape\n  \"sphere").unwrap_err();
        assert_eq!(
            e.to_string(),
            "t.pbrt:2:3: unterminated string (missing closing '\"')"
        );
        let e = toks("Translate 1 2 3 @").unwrap_err();
        assert_eq!(e.to_string(), "t.pbrt:1:17: unexpected character '@'");
        let e = toks("Translate 1-2 3").unwrap_err();
        assert!(
            e.to_string().starts_with("t.pbrt:1:11: malformed number"),
            "{e}"
        );
    }
}
