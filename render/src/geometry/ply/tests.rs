//! Tests for the PLY reader: small files written here in all three formats, error cases,
//! truncation and garbage robustness, and real scene files when available.

use super::*;
use std::io::Write;

/// One property of a test element: (type, name) or list (count type, item type, name).
#[derive(Clone)]
enum P {
    S(&'static str, &'static str),
    L(&'static str, &'static str, &'static str),
}

/// A value of one record: a scalar or a list.
#[derive(Clone)]
enum V {
    S(f64),
    L(Vec<f64>),
}

#[derive(Clone)]
struct El {
    name: &'static str,
    props: Vec<P>,
    rows: Vec<Vec<V>>,
}

fn encode(ty: &str, v: f64, be: bool, out: &mut Vec<u8>) {
    macro_rules! put {
        ($t:ty) => {{
            let x = v as $t;
            out.extend_from_slice(&if be { x.to_be_bytes() } else { x.to_le_bytes() });
        }};
    }
    match ty {
        "char" | "int8" => put!(i8),
        "uchar" | "uint8" => put!(u8),
        "short" | "int16" => put!(i16),
        "ushort" | "uint16" => put!(u16),
        "int" | "int32" => put!(i32),
        "uint" | "uint32" => put!(u32),
        "float" | "float32" => put!(f32),
        "double" | "float64" => put!(f64),
        _ => panic!("test type {ty}"),
    }
}

fn text(ty: &str, v: f64) -> String {
    match ty {
        "float" | "float32" => format!("{}", v as f32),
        "double" | "float64" => format!("{v}"),
        _ => format!("{}", v as i64),
    }
}

/// Writes a PLY file; `format` is "ascii", "binary_little_endian" or "binary_big_endian".
fn write_ply(els: &[El], format: &str) -> Vec<u8> {
    let mut out = format!("ply\nformat {format} 1.0\ncomment test file\n").into_bytes();
    for el in els {
        writeln!(out, "element {} {}", el.name, el.rows.len()).unwrap();
        for p in &el.props {
            match p {
                P::S(t, n) => writeln!(out, "property {t} {n}").unwrap(),
                P::L(c, t, n) => writeln!(out, "property list {c} {t} {n}").unwrap(),
            }
        }
    }
    out.extend_from_slice(b"end_header\n");
    let be = format == "binary_big_endian";
    for el in els {
        for row in &el.rows {
            let mut words = Vec::new();
            for (p, v) in el.props.iter().zip(row) {
                match (p, v) {
                    (P::S(t, _), V::S(x)) if format == "ascii" => words.push(text(t, *x)),
                    (P::S(t, _), V::S(x)) => encode(t, *x, be, &mut out),
                    (P::L(c, t, _), V::L(xs)) if format == "ascii" => {
                        words.push(xs.len().to_string());
                        words.extend(xs.iter().map(|x| text(t, *x)));
                    }
                    (P::L(c, t, _), V::L(xs)) => {
                        encode(c, xs.len() as f64, be, &mut out);
                        for x in xs {
                            encode(t, *x, be, &mut out);
                        }
                    }
                    _ => panic!("row does not match props"),
                }
            }
            if format == "ascii" {
                out.extend_from_slice(words.join(" ").as_bytes());
                out.push(b'\n');
            }
        }
    }
    out
}

const FORMATS: [&str; 3] = ["ascii", "binary_little_endian", "binary_big_endian"];

fn s(vals: &[f64]) -> Vec<V> {
    vals.iter().map(|&x| V::S(x)).collect()
}

fn vertex_el(props: &[&'static str], ty: &'static str, rows: &[&[f64]]) -> El {
    El {
        name: "vertex",
        props: props.iter().map(|n| P::S(ty, n)).collect(),
        rows: rows.iter().map(|r| s(r)).collect(),
    }
}

fn face_el(ct: &'static str, it: &'static str, faces: &[&[f64]]) -> El {
    El {
        name: "face",
        props: vec![P::L(ct, it, "vertex_indices")],
        rows: faces.iter().map(|f| vec![V::L(f.to_vec())]).collect(),
    }
}

fn read(bytes: &[u8]) -> Result<PlyMesh, PlyError> {
    read_ply_bytes(bytes, "t.ply")
}

const QUAD_POS: [[f64; 3]; 4] = [
    [0.0, 0.0, 0.0],
    [1.5, 0.0, -2.25],
    [1.0, 1.0, 0.125],
    [-3.0, 1e-3, 7.0],
];

/// Every packed fast-path layout (and generic fallbacks) decodes exact values, identically
/// in all three formats.
#[test]
fn attribute_layouts_decode_exactly_in_all_formats() {
    let layouts: [&[&str]; 5] = [
        &["x", "y", "z"],
        &["x", "y", "z", "nx", "ny", "nz"],
        &["x", "y", "z", "u", "v"],
        &["x", "y", "z", "nx", "ny", "nz", "u", "v"],
        &["nz", "v", "y", "ny", "x", "u", "z", "nx"], // shuffled: generic path
    ];
    for names in layouts {
        let rows: Vec<Vec<f64>> = (0..4)
            .map(|i| {
                names
                    .iter()
                    .map(|n| match *n {
                        "x" | "y" | "z" => QUAD_POS[i][(n.as_bytes()[0] - b'x') as usize],
                        "nx" | "ny" | "nz" => (n.as_bytes()[1] - b'x') as f64 * 0.5 - i as f64,
                        "u" => 0.25 * i as f64,
                        _ => 1.0 - 0.125 * i as f64,
                    })
                    .collect()
            })
            .collect();
        let row_refs: Vec<&[f64]> = rows.iter().map(|r| r.as_slice()).collect();
        let els = [
            vertex_el(names, "float", &row_refs),
            face_el("uchar", "int", &[&[0.0, 1.0, 2.0], &[0.0, 2.0, 3.0]]),
        ];
        let mut first: Option<PlyMesh> = None;
        for fmt in FORMATS {
            let m = read(&write_ply(&els, fmt)).unwrap();
            let pos: Vec<Vec3> = QUAD_POS
                .iter()
                .map(|p| Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32))
                .collect();
            assert_eq!(m.positions, pos, "{names:?} {fmt}");
            assert_eq!(m.tri_indices, [0, 1, 2, 0, 2, 3]);
            assert!(m.quad_indices.is_empty());
            assert_eq!(m.face_indices, None);
            let has_n = names.contains(&"nx");
            assert_eq!(
                m.normals,
                has_n.then(|| (0..4)
                    .map(|i| Vec3::new(0.0, 0.5, 1.0) - i as f32)
                    .collect())
            );
            let has_uv = names.contains(&"u");
            assert_eq!(
                m.uvs,
                has_uv.then(|| (0..4)
                    .map(|i| Vec2::new(0.25 * i as f32, 1.0 - 0.125 * i as f32))
                    .collect())
            );
            match &first {
                None => first = Some(m),
                Some(f) => assert_eq!(&m, f, "{names:?}: {fmt} differs from ascii"),
            }
        }
    }
}

/// A mesh exercising the general paths: double/int positions, unknown properties, other
/// elements with lists before/between/after, alternative uv names, quads, polygons,
/// face_indices and an extra face list.
fn rich_mesh() -> Vec<El> {
    let vertex = El {
        name: "vertex",
        props: vec![
            P::S("uchar", "red"),
            P::S("double", "z"),
            P::S("double", "x"),
            P::S("float", "texture_s"),
            P::S("short", "y"),
            P::S("float", "texture_t"),
            P::S("int", "flags"),
        ],
        rows: (0..6)
            .map(|i| {
                let f = i as f64;
                s(&[200.0, 0.1 * f, -1.0e10 + f, 0.5 * f, -3.0 * f, 1.0 - f, 7.0])
            })
            .collect(),
    };
    let material = El {
        name: "material",
        props: vec![P::L("int", "float", "params"), P::S("double", "ior")],
        rows: vec![
            vec![V::L(vec![1.0, 2.0, 3.0]), V::S(1.5)],
            vec![V::L(vec![]), V::S(2.0)],
        ],
    };
    let face = El {
        name: "face",
        props: vec![
            P::S("uchar", "flags"),
            P::L("ushort", "uint", "vertex_index"),
            P::L("uchar", "uchar", "tags"),
            P::S("short", "face_indices"),
        ],
        rows: vec![
            vec![
                V::S(1.0),
                V::L(vec![0.0, 1.0, 2.0]),
                V::L(vec![9.0]),
                V::S(-4.0),
            ],
            vec![
                V::S(2.0),
                V::L(vec![0.0, 1.0, 2.0, 3.0]),
                V::L(vec![]),
                V::S(5.0),
            ],
            vec![
                V::S(3.0),
                V::L(vec![5.0, 4.0, 3.0, 2.0, 1.0]),
                V::L(vec![1.0, 2.0]),
                V::S(6.0),
            ],
        ],
    };
    let edge = El {
        name: "edge",
        props: vec![P::S("int", "vertex1"), P::S("int", "vertex2")],
        rows: vec![s(&[0.0, 1.0]), s(&[1.0, 2.0])],
    };
    vec![material, vertex, edge.clone(), face, edge]
}

#[test]
fn general_layout_with_extra_elements_decodes_exactly() {
    let mut first: Option<PlyMesh> = None;
    for fmt in FORMATS {
        let m = read(&write_ply(&rich_mesh(), fmt)).unwrap();
        let pos: Vec<Vec3> = (0..6)
            .map(|i| {
                let f = i as f64;
                Vec3::new((-1.0e10 + f) as f32, (-3.0 * f) as f32, (0.1 * f) as f32)
            })
            .collect();
        assert_eq!(m.positions, pos, "{fmt}");
        assert_eq!(m.normals, None);
        let uv: Vec<Vec2> = (0..6)
            .map(|i| Vec2::new(0.5 * i as f32, 1.0 - i as f32))
            .collect();
        assert_eq!(m.uvs, Some(uv));
        assert_eq!(m.tri_indices, [0, 1, 2, 5, 4, 3, 5, 3, 2, 5, 2, 1]);
        assert_eq!(m.quad_indices, [0, 1, 2, 3]);
        assert_eq!(m.face_indices, Some(vec![-4, 5, 6]));
        assert_eq!(m.polygons_triangulated, 1);
        match &first {
            None => first = Some(m),
            Some(f) => assert_eq!(&m, f, "{fmt} differs from ascii"),
        }
    }
}

/// The fast face path (uchar count, int indices, int face_indices) including quads.
#[test]
fn fast_face_path_with_face_indices_and_quads() {
    let verts: Vec<&[f64]> = vec![&[0.0, 0.0, 0.0][..]; 5];
    let mut face = face_el(
        "uchar",
        "uint",
        &[
            &[0.0, 1.0, 2.0, 3.0],
            &[4.0, 3.0, 2.0],
            &[0.0, 1.0, 2.0, 3.0, 4.0],
        ],
    );
    face.props.push(P::S("int", "face_indices"));
    for (row, fi) in face.rows.iter_mut().zip([10.0, -1.0, 2147483647.0]) {
        row.push(V::S(fi));
    }
    let els = [vertex_el(&["x", "y", "z"], "float", &verts), face];
    for fmt in FORMATS {
        let m = read(&write_ply(&els, fmt)).unwrap();
        assert_eq!(m.quad_indices, [0, 1, 2, 3], "{fmt}");
        assert_eq!(m.tri_indices, [4, 3, 2, 0, 1, 2, 0, 2, 3, 0, 3, 4], "{fmt}");
        assert_eq!(m.face_indices, Some(vec![10, -1, i32::MAX]), "{fmt}");
        assert_eq!(m.polygons_triangulated, 1);
        assert_eq!(m.positions.len(), 5);
    }
}

fn err_string(bytes: &[u8]) -> String {
    match read(bytes) {
        Ok(m) => panic!("expected an error, got {m:?}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn bad_faces_name_the_face_in_every_format_and_path() {
    let verts: Vec<&[f64]> = vec![&[0.0, 0.0, 0.0][..]; 3];
    for (ct, it) in [("uchar", "int"), ("int", "int"), ("uchar", "ushort")] {
        for fmt in FORMATS {
            let v = vertex_el(&["x", "y", "z"], "float", &verts);
            let out_of_range = [
                v.clone(),
                face_el(ct, it, &[&[0.0, 1.0, 2.0], &[0.0, 3.0, 1.0]]),
            ];
            assert_eq!(
                err_string(&write_ply(&out_of_range, fmt)),
                "t.ply: face 1: vertex index 3 out of range (vertex count 3)",
                "{ct} {it} {fmt}"
            );
            let quad_oob = [v.clone(), face_el(ct, it, &[&[0.0, 1.0, 2.0, 7.0]])];
            assert_eq!(
                err_string(&write_ply(&quad_oob, fmt)),
                "t.ply: face 0: vertex index 7 out of range (vertex count 3)",
            );
            let too_small = [v.clone(), face_el(ct, it, &[&[0.0, 1.0, 2.0], &[0.0, 1.0]])];
            assert_eq!(
                err_string(&write_ply(&too_small, fmt)),
                "t.ply: face 1: has 2 vertices (need at least 3)"
            );
            if it == "int" {
                let negative = [v, face_el(ct, it, &[&[0.0, -1.0, 2.0]])];
                assert_eq!(
                    err_string(&write_ply(&negative, fmt)),
                    "t.ply: face 0: vertex index -1 out of range (vertex count 3)"
                );
            }
        }
    }
}

#[test]
fn error_messages_say_where() {
    let verts: Vec<&[f64]> = vec![&[1.0, 2.0, 3.0][..]; 4];
    let els = [
        vertex_el(
            &["x", "y", "z", "nx", "ny", "nz", "u", "v"],
            "float",
            &[&[0.0; 8][..]; 4],
        ),
        face_el("uchar", "int", &[&[0.0, 1.0, 2.0]]),
    ];
    let le = write_ply(&els, "binary_little_endian");
    let header_len = le.len() - 4 * 32 - 13;
    // Cut 8 bytes into vertex 2.
    assert_eq!(
        err_string(&le[..header_len + 2 * 32 + 24]),
        "t.ply: truncated: vertex 2 of 4 needs 8 more bytes"
    );
    assert_eq!(
        err_string(&le[..le.len() - 3]),
        "t.ply: truncated: face 0 of 1 needs 3 more bytes"
    );
    let ascii = write_ply(
        &[
            vertex_el(&["x", "y", "z"], "float", &verts),
            face_el("uchar", "int", &[]),
        ],
        "ascii",
    );
    let bad = String::from_utf8(ascii).unwrap().replacen(
        "1 2 3\n1 2 3\n1 2 3",
        "1 2 3\n1 2 3\n1 zz 3",
        1,
    );
    // Header is 10 lines; the bad value is on data line 3.
    assert_eq!(
        err_string(bad.as_bytes()),
        "t.ply: ascii line 13: vertex 2, property \"y\": cannot parse \"zz\" as float"
    );
    let short = bad.replacen("1 zz 3\n1 2 3\n", "1 2 3\n1 2", 1);
    assert_eq!(
        err_string(short.as_bytes()),
        "t.ply: ascii line 14: unexpected end of data in vertex 3 of 4"
    );
    assert_eq!(
        err_string(b"PK\x03\x04zipfile"),
        "t.ply: not a PLY file (first line is not \"ply\")"
    );
    assert!(
        err_string(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty half x\n")
            .starts_with("t.ply: header line 4: unknown property type")
    );
}

#[test]
fn gzip_is_detected_by_magic_bytes() {
    let plain = write_ply(&rich_mesh(), "binary_big_endian");
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    enc.write_all(&plain).unwrap();
    let gz = enc.finish().unwrap();
    assert_eq!(&gz[..2], [0x1f, 0x8b]);
    let expect = read(&plain).unwrap();
    assert_eq!(read_ply_bytes(&gz, "no_extension").unwrap(), expect);

    let dir = std::env::temp_dir().join(format!("scratch-ply-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("mesh.ply.gz");
    std::fs::write(&path, &gz).unwrap();
    assert_eq!(read_ply(&path).unwrap(), expect);
    std::fs::remove_dir_all(&dir).unwrap();

    assert!(matches!(
        read(&gz[..gz.len() / 2]),
        Err(PlyError::Gzip { .. })
    ));
    let missing = read_ply(Path::new("/nonexistent/dir/m.ply"))
        .unwrap_err()
        .to_string();
    assert!(
        missing.starts_with("/nonexistent/dir/m.ply: cannot read:"),
        "{missing}"
    );
}

/// Cutting a valid binary file anywhere is an error; cutting ascii never panics and is an
/// error whenever a whole token is lost.
#[test]
fn truncation_anywhere_is_an_error() {
    let packed = vec![
        vertex_el(
            &["x", "y", "z", "nx", "ny", "nz"],
            "float",
            &[&[0.5; 6][..]; 3],
        ),
        face_el("uchar", "int", &[&[0.0, 1.0, 2.0], &[2.0, 1.0, 0.0, 1.0]]),
    ];
    for els in [packed, rich_mesh()] {
        for fmt in ["binary_little_endian", "binary_big_endian"] {
            let full = write_ply(&els, fmt);
            assert!(read(&full).is_ok());
            for cut in 0..full.len() {
                assert!(
                    read(&full[..cut]).is_err(),
                    "{fmt} cut at {cut} of {}",
                    full.len()
                );
            }
            let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
            enc.write_all(&full).unwrap();
            let gz = enc.finish().unwrap();
            for cut in 2..gz.len() {
                assert!(read(&gz[..cut]).is_err(), "gz {fmt} cut at {cut}");
            }
        }
        let full = write_ply(&els, "ascii");
        let last_token = full[..full.len() - 1]
            .iter()
            .rposition(|&b| b == b' ' || b == b'\n')
            .unwrap();
        for cut in 0..=last_token {
            assert!(read(&full[..cut]).is_err(), "ascii cut at {cut}");
        }
    }
}

/// Deterministic xorshift generator for the garbage tests.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
}

#[test]
fn garbage_never_panics() {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    for _ in 0..3000 {
        let len = (rng.next() % 512) as usize;
        let bytes: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
        assert!(read(&bytes).is_err());
    }
    // Valid headers followed by random data, and randomly corrupted valid files.
    let headers = [
        "ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\nelement face 4\nproperty list uchar int vertex_indices\nend_header\n",
        "ply\nformat binary_big_endian 1.0\nelement e 3\nproperty list int short l\nelement vertex 5\nproperty double z\nproperty char y\nproperty ushort x\nelement face 4\nproperty list int uint vertex_indices\nproperty int face_indices\nend_header\n",
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n",
    ];
    for h in headers {
        for _ in 0..2000 {
            let len = (rng.next() % 200) as usize;
            let mut bytes = h.as_bytes().to_vec();
            if h.contains("ascii") {
                let alphabet = b"0123456789 \n-+.e";
                bytes.extend((0..len).map(|_| alphabet[(rng.next() % 16) as usize]));
            } else {
                bytes.extend((0..len).map(|_| (rng.next() % 7) as u8));
            }
            let _ = read(&bytes);
        }
    }
    let valid: Vec<Vec<u8>> = FORMATS.iter().map(|f| write_ply(&rich_mesh(), f)).collect();
    for base in &valid {
        for _ in 0..3000 {
            let mut bytes = base.clone();
            for _ in 0..1 + rng.next() % 4 {
                let i = (rng.next() % bytes.len() as u64) as usize;
                bytes[i] = rng.next() as u8;
            }
            let _ = read(&bytes);
        }
    }
}

fn bmw_dir() -> Option<std::path::PathBuf> {
    crate::test_scenes::scene_file("bmw-m6/geometry")
}

/// Reads `element <name> <count>` from a header in plain text.
fn header_count(bytes: &[u8], name: &str) -> usize {
    let end = bytes.windows(10).position(|w| w == b"end_header").unwrap();
    let head = std::str::from_utf8(&bytes[..end]).unwrap();
    head.lines()
        .find_map(|l| l.strip_prefix(&format!("element {name} ")))
        .map_or(0, |c| c.trim().parse().unwrap())
}

#[test]
fn real_bmw_file_matches_its_header() {
    let Some(dir) = bmw_dir() else { return };
    let path = dir.join("mesh_00002.ply");
    let bytes = std::fs::read(&path).unwrap();
    let m = read_ply(&path).unwrap();
    let nv = header_count(&bytes, "vertex");
    let nf = header_count(&bytes, "face");
    assert_eq!(m.positions.len(), nv);
    assert_eq!(m.normals.as_ref().map(Vec::len), Some(nv));
    assert_eq!(m.uvs.as_ref().map(Vec::len), Some(nv));
    assert_eq!(m.tri_indices.len() / 3 + m.quad_indices.len() / 4, nf);
    // First vertex straight from the bytes after the header (x y z nx ny nz u v floats).
    let start = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .unwrap()
        + 11;
    let f =
        |k: usize| f32::from_le_bytes(bytes[start + 4 * k..start + 4 * k + 4].try_into().unwrap());
    assert_eq!(m.positions[0], Vec3::new(f(0), f(1), f(2)));
    assert_eq!(m.normals.unwrap()[0], Vec3::new(f(3), f(4), f(5)));
    assert_eq!(m.uvs.unwrap()[0], Vec2::new(f(6), f(7)));
}

#[test]
fn all_bmw_files_load() {
    let Some(dir) = bmw_dir() else { return };
    let mut tris = 0;
    let mut files = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "ply") {
            let m = read_ply(&path).unwrap();
            assert!(m.quad_indices.is_empty() && m.polygons_triangulated == 0);
            tris += m.tri_indices.len() / 3;
            files += 1;
        }
    }
    assert_eq!((files, tris), (114, 792_746));
}
