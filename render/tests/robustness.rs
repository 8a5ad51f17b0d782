//! Nothing panics on user input: randomly damaged scene files either load (and render)
//! or give an error.

use rayfarm_render::builder::{Overrides, build_scene};
use rayfarm_render::diag::Diagnostics;
use rayfarm_render::parse::parse_str;
use rayfarm_render::render::{Progress, render};
use std::path::Path;

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const SNIPPETS: &[&str] = &[
    " [ ",
    " ] ",
    " \"",
    " -1e30 ",
    " 0 ",
    " nan ",
    " 1e-40 ",
    " \"float radius\" ",
    " \"integer indices\" [ 9 9 9 ] ",
    " AttributeEnd ",
    " ObjectBegin \"o\" ",
    " ObjectInstance \"o\" ",
    " Scale 0 0 0 ",
    " \"rgb L\" [ -1 2 3 ] ",
    " Shape \"sphere\" \"float radius\" [ -2 ] ",
    " Material \"mix\" \"string materials\" [ \"a\" \"a\" ] ",
    " \"float fov\" [ 0 ] ",
    " Texture \"t\" \"float\" \"checkerboard\" \"integer dimension\" 7 ",
];

#[test]
fn damaged_scenes_never_panic() {
    let base = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/cornell-glass/scene.pbrt"),
    )
    .unwrap();
    let base = base.replace(
        "\"integer xresolution\" [ 400 ] \"integer yresolution\" [ 400 ]",
        "\"integer xresolution\" [ 6 ] \"integer yresolution\" [ 5 ]",
    );
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let (mut ok, mut err) = (0, 0);
    for _ in 0..2000 {
        let mut s = base.clone().into_bytes();
        for _ in 0..1 + rng.below(3) {
            if s.is_empty() {
                break;
            }
            let at = rng.below(s.len());
            match rng.below(4) {
                0 => {
                    let n = rng.below(40).min(s.len() - at);
                    s.drain(at..at + n);
                }
                1 => {
                    let snip = SNIPPETS[rng.below(SNIPPETS.len())];
                    s.splice(at..at, snip.bytes());
                }
                2 => {
                    let set = b"0123456789.-e[]\" #\nAZaz";
                    s[at] = set[rng.below(set.len())];
                }
                _ => {
                    let n = rng.below(60).min(s.len() - at);
                    let piece: Vec<u8> = s[at..at + n].to_vec();
                    let to = rng.below(s.len());
                    s.splice(to..to, piece);
                }
            }
        }
        let text = String::from_utf8_lossy(&s).to_string();
        let result = std::panic::catch_unwind(|| {
            let mut diag = Diagnostics::default();
            let desc = parse_str("damaged.pbrt", &text, Path::new("."), &mut diag)
                .map_err(|e| e.to_string())?;
            let (mut scene, _) =
                build_scene(&desc, &Overrides::default(), &mut diag).map_err(|e| e.to_string())?;
            scene.settings.spp = 1;
            let _ = render(&scene, 1, &Progress::default());
            Ok::<(), String>(())
        });
        match result {
            Ok(Ok(())) => ok += 1,
            Ok(Err(e)) => {
                assert!(e.starts_with("damaged.pbrt"), "error without location: {e}");
                err += 1
            }
            Err(_) => panic!("panic on damaged scene:\n{text}"),
        }
    }
    eprintln!("{ok} damaged scenes rendered, {err} rejected with an error");
    assert!(ok > 0 && err > 0);
}
