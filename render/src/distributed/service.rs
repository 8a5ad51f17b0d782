//! The services of a distributed render (docs/architecture.md, "Services and the flow of a ray"): what a worker can be allocated
//! to, and where each kind of record goes.
//!
//! Camera work runs in `Trace(root)` (primary rays start tracing where they are made),
//! and the environment lookup of an escaped path runs where the miss is found: next-event
//! estimation needs the lights, environment maps included, wherever a hit is shaded, so
//! the map is resident there and a separate service would only add a transfer.

use std::fmt;

/// One service. `Trace(t)` holds treelet `t`; the others hold no geometry.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Service {
    /// Traces rays through treelet `t` (and shades hits whose material data it holds).
    Trace(u32),
    /// Shades hits whose textures are in texture partitions.
    Shade,
    /// Accumulates samples into the film.
    Accum,
}

impl Service {
    /// Wire code.
    pub fn code(self) -> u32 {
        match self {
            Service::Shade => 1,
            Service::Accum => 3,
            Service::Trace(t) => 16 + t,
        }
    }

    /// From a wire code.
    pub fn from_code(c: u32) -> Option<Service> {
        Some(match c {
            1 => Service::Shade,
            3 => Service::Accum,
            c if c >= 16 => Service::Trace(c - 16),
            _ => return None,
        })
    }
}

impl fmt::Display for Service {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Service::Trace(t) => write!(f, "trace[{t}]"),
            Service::Shade => write!(f, "shade"),
            Service::Accum => write!(f, "accum"),
        }
    }
}

impl Service {
    /// Parse the [`Display`](fmt::Display) form (`trace[3]`, `shade`, `accum`): how
    /// services are named on the command line, in gRPC messages and in metrics.
    pub fn parse(s: &str) -> Option<Service> {
        match s.trim() {
            "shade" => Some(Service::Shade),
            "accum" => Some(Service::Accum),
            t => t
                .strip_prefix("trace[")
                .and_then(|r| r.strip_suffix(']'))
                .and_then(|t| t.parse().ok())
                .map(Service::Trace),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for s in [
            Service::Trace(0),
            Service::Trace(17),
            Service::Shade,
            Service::Accum,
        ] {
            assert_eq!(Service::parse(&s.to_string()), Some(s));
        }
        assert_eq!(Service::parse("trace[x]"), None);
        assert_eq!(Service::parse("render"), None);
    }

    #[test]
    fn codes_round_trip() {
        for s in [
            Service::Shade,
            Service::Accum,
            Service::Trace(0),
            Service::Trace(77),
        ] {
            assert_eq!(Service::from_code(s.code()), Some(s));
        }
        assert_eq!(Service::from_code(9), None);
        assert_eq!(Service::from_code(0), None);
        assert_eq!(Service::Trace(3).to_string(), "trace[3]");
    }
}
