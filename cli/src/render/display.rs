//! The image so far sent to a running tev viewer as it renders (pbrt-v4's
//! `--display-server HOST:PORT`): artists watch the render converge in the viewer they
//! already use, with its exposure and channel tools.
//!
//! The protocol is tev's IPC, as pbrt-v4 speaks it: each message is its total length
//! (i32, little-endian, counting these 4 bytes), a type byte and its fields; strings
//! end with a NUL. `CreateImage` (4) names the image and gives its size and channels;
//! `UpdateImage` (3) carries one channel of one tile (x, y, width, height, then the
//! tile's floats row by row). Tiles are 128 pixels square, and a tile whose values did
//! not change since they were last sent is not sent again.

use anyhow::{Result, bail};
use rayfarm_render::render::Image;
use std::hash::{DefaultHasher, Hash, Hasher};
use std::io::Write;
use std::net::{TcpStream, ToSocketAddrs};
use std::time::Duration;

/// Side of the square tiles sent, in pixels.
pub const TILE: u32 = 128;
/// tev's message types used here.
const CREATE_IMAGE: u8 = 4;
const UPDATE_IMAGE: u8 = 3;
const CHANNELS: [&str; 3] = ["R", "G", "B"];

/// A connection to a tev viewer showing one render. Sending is best effort: a viewer
/// that is not running, or goes away, costs a warning and a new attempt at the next
/// update, never the render.
pub struct DisplayServer {
    addr: String,
    title: String,
    width: u32,
    height: u32,
    stream: Option<TcpStream>,
    /// The hash of each (tile, channel) as last sent; `None` after (re)connecting.
    sent: Vec<Option<u64>>,
    warned: bool,
}

impl DisplayServer {
    /// A display for an image of `width`×`height` titled `title`, at `addr`
    /// (`HOST:PORT`, checked here); it connects when it first sends.
    pub fn new(addr: &str, title: &str, width: u32, height: u32) -> Result<DisplayServer> {
        match addr.rsplit_once(':') {
            Some((host, port)) if !host.is_empty() && port.parse::<u16>().is_ok() => {}
            _ => bail!("--display-server {addr}: expected HOST:PORT, e.g. localhost:14158"),
        }
        let tiles = (width.div_ceil(TILE) * height.div_ceil(TILE)) as usize;
        Ok(DisplayServer {
            addr: addr.to_string(),
            title: title.to_string(),
            width,
            height,
            stream: None,
            sent: vec![None; tiles * CHANNELS.len()],
            warned: false,
        })
    }

    /// Send `image` (the film so far): the image is created in the viewer on the first
    /// send after connecting, then only changed tiles go.
    pub fn show(&mut self, image: &Image) {
        if image.width != self.width || image.height != self.height {
            return;
        }
        if let Err(e) = self.try_show(image) {
            self.stream = None;
            if !self.warned {
                eprintln!(
                    "warning: display server {}: {e} (trying again at the next update)",
                    self.addr
                );
                self.warned = true;
            }
        }
    }

    fn try_show(&mut self, image: &Image) -> std::io::Result<()> {
        if self.stream.is_none() {
            let stream = connect(&self.addr)?;
            self.stream = Some(stream);
            self.sent.iter_mut().for_each(|h| *h = None);
            let create = create_image(&self.title, self.width, self.height);
            self.send(&create)?;
        }
        let mut tile = 0usize;
        let mut values = Vec::with_capacity((TILE * TILE) as usize);
        for y in (0..self.height).step_by(TILE as usize) {
            for x in (0..self.width).step_by(TILE as usize) {
                let (w, h) = (TILE.min(self.width - x), TILE.min(self.height - y));
                for (c, name) in CHANNELS.iter().enumerate() {
                    values.clear();
                    for row in y..y + h {
                        let at = (row * self.width + x) as usize * 3;
                        values.extend((0..w as usize).map(|i| image.rgb[at + i * 3 + c]));
                    }
                    let mut hasher = DefaultHasher::new();
                    values.iter().for_each(|v| v.to_bits().hash(&mut hasher));
                    let hash = hasher.finish();
                    let slot = tile * CHANNELS.len() + c;
                    if self.sent[slot] == Some(hash) {
                        continue;
                    }
                    let msg = update_image(&self.title, name, [x, y, w, h], &values);
                    self.send(&msg)?;
                    self.sent[slot] = Some(hash);
                }
                tile += 1;
            }
        }
        Ok(())
    }

    fn send(&mut self, msg: &[u8]) -> std::io::Result<()> {
        match &mut self.stream {
            Some(s) => s.write_all(msg),
            None => Err(std::io::Error::from(std::io::ErrorKind::NotConnected)),
        }
    }
}

/// Connect with the timeouts pbrt-v4 uses (3 s), so a viewer that stops reading does
/// not stall the render for long.
fn connect(addr: &str) -> std::io::Result<TcpStream> {
    let timeout = Duration::from_secs(3);
    let mut last = std::io::Error::from(std::io::ErrorKind::AddrNotAvailable);
    for a in addr.to_socket_addrs()? {
        match TcpStream::connect_timeout(&a, timeout) {
            Ok(s) => {
                s.set_write_timeout(Some(timeout))?;
                s.set_nodelay(true)?;
                return Ok(s);
            }
            Err(e) => last = e,
        }
    }
    Err(last)
}

/// A message of type `kind` with `body`, its length in front.
fn message(kind: u8, body: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let mut m = vec![0u8; 4];
    m.push(kind);
    body(&mut m);
    let len = m.len() as i32;
    m[..4].copy_from_slice(&len.to_le_bytes());
    m
}

fn put_str(m: &mut Vec<u8>, s: &str) {
    m.extend_from_slice(s.as_bytes());
    m.push(0);
}

fn put_i32(m: &mut Vec<u8>, v: u32) {
    m.extend_from_slice(&(v as i32).to_le_bytes());
}

/// `CreateImage`: grab focus, the title, the size and the channel names.
fn create_image(title: &str, width: u32, height: u32) -> Vec<u8> {
    message(CREATE_IMAGE, |m| {
        m.push(1);
        put_str(m, title);
        put_i32(m, width);
        put_i32(m, height);
        put_i32(m, CHANNELS.len() as u32);
        CHANNELS.iter().for_each(|c| put_str(m, c));
    })
}

/// `UpdateImage`: one channel's values over the tile `[x, y, width, height]`.
fn update_image(title: &str, channel: &str, tile: [u32; 4], values: &[f32]) -> Vec<u8> {
    message(UPDATE_IMAGE, |m| {
        m.push(0);
        put_str(m, title);
        put_str(m, channel);
        tile.iter().for_each(|&v| put_i32(m, v));
        values
            .iter()
            .for_each(|v| m.extend_from_slice(&v.to_le_bytes()));
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_are_laid_out_as_tev_reads_them() {
        let c = create_image("t", 300, 200);
        assert_eq!(
            i32::from_le_bytes(c[..4].try_into().unwrap()) as usize,
            c.len()
        );
        assert_eq!(c[4], CREATE_IMAGE);
        assert_eq!(&c[5..8], &[1, b't', 0]);
        assert_eq!(&c[8..12], &300i32.to_le_bytes());
        assert_eq!(&c[16..20], &3i32.to_le_bytes());
        assert_eq!(&c[20..], b"R\0G\0B\0");
        let u = update_image("t", "G", [128, 0, 2, 1], &[1.5, -2.0]);
        assert_eq!(u.len(), 4 + 1 + 1 + 2 + 2 + 16 + 8);
        assert_eq!(&u[4..10], &[UPDATE_IMAGE, 0, b't', 0, b'G', 0]);
        assert_eq!(&u[10..14], &128i32.to_le_bytes());
        assert_eq!(&u[26..30], &1.5f32.to_le_bytes());
    }

    #[test]
    fn addresses_without_a_port_are_refused() {
        for bad in ["localhost", ":14158", "host:", "host:99999", "host:x"] {
            let e = DisplayServer::new(bad, "t", 4, 4)
                .err()
                .unwrap()
                .to_string();
            assert!(e.contains("HOST:PORT"), "{bad}: {e}");
        }
        assert!(DisplayServer::new("[::1]:14158", "t", 4, 4).is_ok());
    }
}
