//! Reading pbrt-v4 scene files: tokenizer, typed parameters, and the directive parser
//! that produces a [`SceneDesc`].

mod desc;
mod loc;
mod params;
mod parser;
pub mod tokenizer;

pub use desc::*;
pub use loc::{Loc, ParseError, syntax};
pub use params::{Param, ParamError, ParamSet, ParamType, Values};
pub use parser::{look_at, parse_file, parse_str, read_maybe_gz};

#[cfg(test)]
mod tests;
