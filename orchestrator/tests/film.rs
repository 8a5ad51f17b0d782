//! Films through real Redis shards in row bands: an 8K-wide film spans several bands,
//! each a Redis value under the band bound, and two Accum workers' films (bands spread
//! over two shards) sum into the image a single film would give.

use rayfarm_orchestrator::assemble::Assembly;
use rayfarm_orchestrator::cluster::RedisServer;
use rayfarm_proto::shards::{Shards, shard_of};
use rayfarm_proto::v1::FilmPart;
use rayfarm_render::distributed::film_bytes::{BAND_BYTES, band_rows, bands, encode_band};
use rayfarm_render::film::PixelBuffer;
use std::time::Duration;

/// Write `film` in bands as an Accum worker (id `worker`) does; its parts.
async fn commit(shards: &Shards, worker: u32, film: &PixelBuffer, counts: &[u32]) -> Vec<FilmPart> {
    let mut parts = Vec::new();
    for (i, rows) in bands(film.size.y, band_rows(film.size.x)).enumerate() {
        let bytes = encode_band(film, counts, rows.clone());
        assert!(
            bytes.len() <= BAND_BYTES + 64,
            "a band of {} bytes",
            bytes.len()
        );
        let shard = (shard_of(worker as u64, shards.len()) + i) % shards.len();
        let key = format!("rf:0000000000000001:film:{worker}:1:{i}");
        shards.put_raw(shard, &key, &bytes).await.unwrap();
        parts.push(FilmPart {
            shard: shard as u32,
            key,
            hash: xxhash_rust::xxh3::xxh3_64(&bytes),
            y0: rows.start,
            rows: rows.end - rows.start,
        });
    }
    parts
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_8k_wide_film_in_bands_over_two_shards_assembles_into_the_image() {
    let a = RedisServer::start("film-test-a").expect("redis-server");
    let b = RedisServer::start("film-test-b").expect("redis-server");
    let shards = Shards::connect(&[a.url.clone(), b.url.clone()], Duration::from_secs(5))
        .await
        .unwrap();
    // 7680 × 600: 3 bands of at most 242 rows (64 MiB), 166 MB per film.
    let (w, h) = (7680u32, 600u32);
    let n = (w * h) as usize;
    let mut films = Vec::new();
    for worker in [16384u32, 16385] {
        let mut f = PixelBuffer::new(glam::UVec2::new(w, h));
        for (i, s) in f.sums.iter_mut().enumerate() {
            // Worker 16384 holds the odd pixels' sample, 16385 the even ones', weight 2.
            if (i % 2 == 1) == (worker == 16384) {
                *s = [(i % 1000) as f64 * 2.0, 2.0, 4.0, 2.0];
            }
        }
        let counts: Vec<u32> = (0..n)
            .map(|i| ((i % 2 == 1) == (worker == 16384)) as u32)
            .collect();
        films.push(commit(&shards, worker, &f, &counts).await);
    }
    assert_eq!(films[0].len(), 3);
    assert!(films.iter().flatten().any(|p| p.shard == 0));
    assert!(films.iter().flatten().any(|p| p.shard == 1));
    let asm = Assembly {
        size: (w, h),
        spp: 1,
        imaging_ratio: 1.0,
        films,
        weights: false,
    };
    let r = asm.run(&shards).await.expect("assembled");
    assert_eq!((r.image.width, r.image.height), (w, h));
    assert!(r.sample_counts.iter().all(|&c| c == 1));
    for (i, px) in r.image.rgb.chunks(3).enumerate() {
        assert_eq!(px, [(i % 1000) as f32, 1.0, 2.0], "pixel {i}");
    }

    // A band damaged on its shard fails the assembly, naming it.
    let p = asm.films[1][2].clone();
    let mut bytes = shards
        .get_raw(p.shard as usize, &p.key)
        .await
        .unwrap()
        .unwrap();
    bytes[1000] ^= 0x40;
    shards
        .put_raw(p.shard as usize, &p.key, &bytes)
        .await
        .unwrap();
    let e = asm.run(&shards).await.err().expect("refused").to_string();
    assert!(e.contains(&p.key) && e.contains("damaged"), "{e}");
}
