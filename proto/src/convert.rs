//! Conversions between the render core's scheduling types and their `rayfarm.v1` wire
//! form, in one place for both ends (the worker that sends bag metadata and the
//! orchestrator that schedules it).

use crate::v1;
use rayfarm_render::distributed::scheduler::BagMeta;
use rayfarm_render::distributed::service::Service;

impl From<&BagMeta> for v1::BagMeta {
    fn from(m: &BagMeta) -> Self {
        v1::BagMeta {
            id: m.id,
            service: m.dest.to_string(),
            records: m.records,
            rays: m.rays,
            raw_bytes: m.raw_bytes,
            bytes: m.bytes,
        }
    }
}

/// The scheduler's view of a bag announced on the wire, bound for `dest` (the service
/// name on the wire, already parsed and checked by the caller).
pub fn bag_meta(w: &v1::BagMeta, dest: Service) -> BagMeta {
    BagMeta {
        id: w.id,
        dest,
        records: w.records,
        rays: w.rays,
        raw_bytes: w.raw_bytes,
        bytes: w.bytes,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bag_meta_round_trips_through_the_wire() {
        let m = BagMeta {
            id: 1 << 63 | 7,
            dest: Service::Trace(3),
            records: 11,
            rays: 40,
            raw_bytes: 1 << 20,
            bytes: 4096,
        };
        let w = v1::BagMeta::from(&m);
        assert_eq!(w.service, "trace[3]");
        assert_eq!(bag_meta(&w, Service::parse(&w.service).unwrap()), m);
    }
}
