//! The image from the Accum workers' committed films, read band by band from the shards.
//! The orchestrator (in the operator's process) holds one band of sums and the resolved
//! image, never a whole film: an 8K film is ~1.2 GB of sums and counts per Accum worker,
//! its RGB image 0.4 GB. Every band is checked (hash, header, rows) before it is added,
//! and every pixel must count exactly spp samples, so a damaged or incomplete film fails
//! the job instead of becoming an image.

use rayfarm_proto::shards::{ShardError, Shards};
use rayfarm_proto::v1::FilmPart;
use rayfarm_render::distributed::film_bytes::{Band, FilmError, band_rows, bands};
use rayfarm_render::film::resolve_pixel;
use rayfarm_render::render::Image;
use std::future::Future;
use std::ops::Range;

/// What the render phase left to assemble: the committed films (each its row bands) and
/// what the image must be.
#[derive(Clone, Debug)]
pub struct Assembly {
    /// Film width and height.
    pub size: (u32, u32),
    /// Samples every pixel must count.
    pub spp: u32,
    /// The film's imaging ratio (applied as the pixels are resolved).
    pub imaging_ratio: f32,
    /// The committed films, each as its parts.
    pub films: Vec<Vec<FilmPart>>,
    /// Keep each pixel's sum of filter weights ([`Assembled::weights`]): what the noise
    /// estimate of a render in chunks needs besides the image.
    pub weights: bool,
}

/// The assembled image and each pixel's sample count.
pub struct Assembled {
    /// The image.
    pub image: Image,
    /// Samples counted per pixel (row-major).
    pub sample_counts: Vec<u32>,
    /// Each pixel's sum of filter weights (row-major), when the assembly asked for them
    /// (empty otherwise).
    pub weights: Vec<f32>,
}

/// Why the films could not become the image.
#[derive(Debug, thiserror::Error)]
pub enum AssembleError {
    /// A shard did not answer.
    #[error("reading film part {key} from shard {shard}: {source}")]
    Read {
        /// The part's key.
        key: String,
        /// Its shard.
        shard: u32,
        /// Why.
        #[source]
        source: ShardError,
    },
    /// The part is not where the commit said.
    #[error("film part {key} is not on shard {shard}")]
    Missing {
        /// The part's key.
        key: String,
        /// Its shard.
        shard: u32,
    },
    /// The part's bytes are not the ones committed.
    #[error("film part {key} is damaged (its hash is not the committed one)")]
    Hash {
        /// The part's key.
        key: String,
    },
    /// The part's bytes are not a valid band.
    #[error("film part {key}: {source}")]
    Band {
        /// The part's key.
        key: String,
        /// Why.
        #[source]
        source: FilmError,
    },
    /// The part holds other rows, or a film of another size, than committed.
    #[error(
        "film part {key} holds rows {got:?} of a {w}x{h} film; the commit said rows {want:?} of {fw}x{fh}"
    )]
    Mismatch {
        /// The part's key.
        key: String,
        /// Rows it holds.
        got: Range<u32>,
        /// Its film's size.
        w: u32,
        /// Its film's height.
        h: u32,
        /// Rows committed.
        want: Range<u32>,
        /// The job's film width.
        fw: u32,
        /// The job's film height.
        fh: u32,
    },
    /// A film's parts do not cover its rows once each.
    #[error("committed film #{film} does not cover every row once: {what}")]
    Coverage {
        /// Which film (in commit order).
        film: usize,
        /// What is wrong.
        what: String,
    },
    /// A pixel's samples were lost or counted twice.
    #[error(
        "pixel ({x}, {y}) of the film counted {n} samples, not {spp}: samples were lost or counted twice"
    )]
    Count {
        /// Column.
        x: u32,
        /// Row.
        y: u32,
        /// Samples counted.
        n: u32,
        /// Samples it should have.
        spp: u32,
    },
}

/// Where the parts are read from: the shards, or (in the state's tests) memory.
pub trait PartSource: Sync {
    /// The value under `key` on shard `shard`, if any.
    fn get(
        &self,
        shard: u32,
        key: &str,
    ) -> impl Future<Output = Result<Option<Vec<u8>>, ShardError>> + Send;
}

impl PartSource for Shards {
    fn get(
        &self,
        shard: u32,
        key: &str,
    ) -> impl Future<Output = Result<Option<Vec<u8>>, ShardError>> + Send {
        self.get_raw(shard as usize, key)
    }
}

impl Assembly {
    /// Read every film band by band and resolve the image: one band of sums (at most
    /// [`rayfarm_render::distributed::film_bytes::BAND_BYTES`]) and one part are held at a
    /// time besides the image and the counts.
    pub async fn run(&self, src: &impl PartSource) -> Result<Assembled, AssembleError> {
        let (w, h) = self.size;
        for (i, f) in self.films.iter().enumerate() {
            covers(f, h).map_err(|what| AssembleError::Coverage { film: i, what })?;
        }
        let px = w as usize * h as usize;
        let mut rgb = Vec::with_capacity(px * 3);
        let mut sample_counts = Vec::with_capacity(px);
        let mut weights = Vec::with_capacity(if self.weights { px } else { 0 });
        let rows = band_rows(w);
        let mut sums = vec![[0.0f64; 4]; rows as usize * w as usize];
        let mut counts = vec![0u32; rows as usize * w as usize];
        for band in bands(h, rows) {
            let n = (band.end - band.start) as usize * w as usize;
            sums[..n].fill([0.0; 4]);
            counts[..n].fill(0);
            for part in self.films.iter().flatten() {
                let got = part.y0..part.y0.saturating_add(part.rows);
                let (a, b) = (got.start.max(band.start), got.end.min(band.end));
                if a >= b {
                    continue;
                }
                let bytes = self.fetch(src, part).await?;
                let bd = Band::read(&bytes).map_err(|source| AssembleError::Band {
                    key: part.key.clone(),
                    source,
                })?;
                if (bd.width, bd.height, bd.y0, bd.rows) != (w, h, part.y0, part.rows) {
                    return Err(AssembleError::Mismatch {
                        key: part.key.clone(),
                        got: bd.y0..bd.y0 + bd.rows,
                        w: bd.width,
                        h: bd.height,
                        want: got,
                        fw: w,
                        fh: h,
                    });
                }
                // Rows a..b: at (y - part.y0) in the part, (y - band.start) in the band.
                let from = (a - part.y0) as usize * w as usize;
                let to = (a - band.start) as usize * w as usize;
                for i in 0..(b - a) as usize * w as usize {
                    let s = bd.sums(from + i);
                    let d = &mut sums[to + i];
                    for k in 0..4 {
                        d[k] += s[k];
                    }
                    counts[to + i] += bd.count(from + i);
                }
            }
            for i in 0..n {
                if counts[i] != self.spp {
                    return Err(AssembleError::Count {
                        x: i as u32 % w,
                        y: band.start + i as u32 / w,
                        n: counts[i],
                        spp: self.spp,
                    });
                }
                rgb.extend_from_slice(&resolve_pixel(&sums[i], self.imaging_ratio));
                if self.weights {
                    weights.push(sums[i][3] as f32);
                }
            }
            sample_counts.extend_from_slice(&counts[..n]);
        }
        Ok(Assembled {
            image: Image {
                width: w,
                height: h,
                rgb,
            },
            sample_counts,
            weights,
        })
    }

    async fn fetch(
        &self,
        src: &impl PartSource,
        part: &FilmPart,
    ) -> Result<Vec<u8>, AssembleError> {
        let bytes = src
            .get(part.shard, &part.key)
            .await
            .map_err(|source| AssembleError::Read {
                key: part.key.clone(),
                shard: part.shard,
                source,
            })?
            .ok_or_else(|| AssembleError::Missing {
                key: part.key.clone(),
                shard: part.shard,
            })?;
        if xxhash_rust::xxh3::xxh3_64(&bytes) != part.hash {
            return Err(AssembleError::Hash {
                key: part.key.clone(),
            });
        }
        Ok(bytes)
    }

    /// Every part's shard and key, owned (to delete them once no assembly reads them).
    pub fn owned_keys(&self) -> impl Iterator<Item = (u32, String)> + '_ {
        self.keys().map(|(s, k)| (s, k.to_string()))
    }

    /// The shard and key of every part it reads.
    pub fn keys(&self) -> impl Iterator<Item = (u32, &str)> {
        self.films
            .iter()
            .flatten()
            .map(|p| (p.shard, p.key.as_str()))
    }
}

/// Check that `parts` cover rows `0..height` once each; what is wrong if not.
fn covers(parts: &[FilmPart], height: u32) -> Result<(), String> {
    let mut rows: Vec<Range<u32>> = parts
        .iter()
        .map(|p| p.y0..p.y0.saturating_add(p.rows))
        .collect();
    rows.sort_by_key(|r| r.start);
    let mut y = 0;
    for r in rows {
        if r.start != y || r.is_empty() {
            return Err(format!("rows {r:?} follow row {y}"));
        }
        y = r.end;
    }
    if y != height {
        return Err(format!("rows end at {y}, not {height}"));
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use rayfarm_render::distributed::film_bytes::encode_band;
    use rayfarm_render::film::PixelBuffer;
    use std::collections::HashMap;

    /// Film parts held in memory, as the shards hold them.
    #[derive(Default)]
    pub(crate) struct Parts(pub HashMap<(u32, String), Vec<u8>>);

    impl PartSource for Parts {
        fn get(
            &self,
            shard: u32,
            key: &str,
        ) -> impl Future<Output = Result<Option<Vec<u8>>, ShardError>> + Send {
            std::future::ready(Ok(self.0.get(&(shard, key.to_string())).cloned()))
        }
    }

    /// Two Accum workers' films of a 7×9 film at 2 spp, one sample each per pixel, in
    /// bands of `rows` rows (different for each: the bands need not line up).
    fn two_films(rows: [u32; 2]) -> (Parts, Assembly) {
        let (w, h) = (7u32, 9u32);
        let mut parts = Parts::default();
        let mut films = Vec::new();
        for (f, r) in rows.into_iter().enumerate() {
            let mut film = PixelBuffer::new(glam::UVec2::new(w, h));
            for i in 0..(w * h) as usize {
                film.sums[i] = [i as f64 + f as f64, 1.0, 2.0, 1.0];
            }
            let counts = vec![1u32; (w * h) as usize];
            let mut list = Vec::new();
            for (i, band) in bands(h, r).enumerate() {
                let bytes = encode_band(&film, &counts, band.clone());
                let part = FilmPart {
                    shard: (i % 3) as u32,
                    key: format!("f{f}:{i}"),
                    hash: xxhash_rust::xxh3::xxh3_64(&bytes),
                    y0: band.start,
                    rows: band.end - band.start,
                };
                parts.0.insert((part.shard, part.key.clone()), bytes);
                list.push(part);
            }
            films.push(list);
        }
        let a = Assembly {
            size: (w, h),
            spp: 2,
            imaging_ratio: 0.5,
            films,
            weights: false,
        };
        (parts, a)
    }

    fn run(parts: &Parts, a: &Assembly) -> Result<Assembled, AssembleError> {
        tokio::runtime::Builder::new_current_thread()
            .build()
            .expect("runtime")
            .block_on(a.run(parts))
    }

    #[test]
    fn films_in_bands_of_any_height_sum_into_the_image() {
        for rows in [[1, 1], [2, 4], [9, 3], [100, 5]] {
            let (parts, a) = two_films(rows);
            let r = run(&parts, &a).expect("assembled");
            assert_eq!((r.image.width, r.image.height), (7, 9));
            assert_eq!(r.sample_counts, vec![2; 63]);
            for (i, px) in r.image.rgb.chunks(3).enumerate() {
                // (i + i + 1) / 2 weight, times the ratio 0.5.
                let want = [(2 * i + 1) as f32 / 4.0, 0.5, 1.0];
                assert_eq!(px, want, "pixel {i} with bands {rows:?}");
            }
        }
    }

    #[test]
    fn a_damaged_missing_or_misplaced_part_fails_naming_it() {
        let (mut parts, a) = two_films([2, 4]);
        let p = a.films[1][1].clone();
        let k = (p.shard, p.key.clone());
        parts.0.get_mut(&k).unwrap()[40] ^= 1;
        let e = run(&parts, &a).err().expect("refused").to_string();
        assert!(e.contains("f1:1") && e.contains("damaged"), "{e}");

        parts.0.remove(&k);
        let e = run(&parts, &a).err().expect("refused").to_string();
        assert!(e.contains("f1:1 is not on shard"), "{e}");

        // A part whose bytes hold other rows than its commit says.
        let (parts, mut a) = two_films([2, 4]);
        let (x, y) = (a.films[0][0].clone(), a.films[0][1].clone());
        a.films[0][0] = FilmPart {
            key: y.key.clone(),
            shard: y.shard,
            hash: y.hash,
            ..x.clone()
        };
        a.films[0][1] = FilmPart {
            key: x.key,
            shard: x.shard,
            hash: x.hash,
            ..y
        };
        let e = run(&parts, &a).err().expect("refused").to_string();
        assert!(
            e.contains("f0:1 holds rows 2..4") && e.contains("said rows 0..2"),
            "{e}"
        );

        // A film with a row band missing.
        let (parts, mut a) = two_films([2, 4]);
        a.films[1].remove(1);
        let e = run(&parts, &a).err().expect("refused").to_string();
        assert!(
            e.contains("committed film #1 does not cover every row once"),
            "{e}"
        );
    }

    #[test]
    fn a_pixel_counting_other_than_spp_fails_the_assembly() {
        let (parts, mut a) = two_films([3, 3]);
        a.spp = 3;
        let e = run(&parts, &a).err().expect("refused").to_string();
        assert!(
            e.contains("pixel (0, 0)") && e.contains("2 samples, not 3"),
            "{e}"
        );
        // A film committed twice counts twice.
        let (parts, mut a) = two_films([3, 3]);
        let again = a.films[0].clone();
        a.films.push(again);
        let e = run(&parts, &a).err().expect("refused").to_string();
        assert!(e.contains("3 samples, not 2"), "{e}");
    }
}
