//! Hostile inputs: the `meshflow` binary under a 2 GiB address-space limit (`ulimit -v`), on
//! generated files made to exhaust memory or time (stacked faces, a 100k-face fan, headers
//! declaring billions of elements, a PNG declaring a 400-megapixel canvas, NaN and huge
//! coordinates). Every run must end on its own with a clean result (exit 0) or a clean error
//! (exit 2, one `meshflow: error:` line): never a signal (abort, out-of-memory kill), a panic
//! or a hang. The check runs also keep their peak memory within a bound linear in the face
//! count, which a list of every intersecting pair would break.
//!
//! One test, run in order, so that the children's peak memory (`getrusage`) is this test's own.
#![cfg(all(target_os = "linux", target_env = "gnu"))]

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// The address-space limit of every run: what an artist's machine might leave meshflow.
const LIMIT_KIB: u64 = 2 << 20;
/// A run that takes longer than this is a hang (the slowest case takes a few seconds).
const TIMEOUT: Duration = Duration::from_secs(120);

struct Run {
    status: ExitStatus,
    stdout: String,
    stderr: String,
}

fn dir() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("meshflow-hostile-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Runs meshflow with `args` under the limit, killing it after [`TIMEOUT`].
fn meshflow(args: &[&str]) -> Run {
    let dir = dir();
    let (out, err) = (dir.join("stdout"), dir.join("stderr"));
    // `exec` keeps meshflow the shell's own process, so the limit and the rusage are its.
    let script = format!("ulimit -v {LIMIT_KIB} && exec \"$0\" \"$@\"");
    let mut child = Command::new("sh")
        .arg("-c")
        .arg(script)
        .arg(env!("CARGO_BIN_EXE_meshflow"))
        .args(args)
        .current_dir(repo())
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&out).unwrap())
        .stderr(std::fs::File::create(&err).unwrap())
        .spawn()
        .expect("run meshflow");
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if start.elapsed() > TIMEOUT {
            let _ = child.kill();
            panic!("meshflow {args:?} hung: still running after {TIMEOUT:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    Run { status, stdout: std::fs::read_to_string(out).unwrap(), stderr: std::fs::read_to_string(err).unwrap() }
}

/// Exit 0 or a clean exit 2, never a signal or a panic; returns whether it succeeded. A
/// clean error is one `meshflow: error:` line, after any progress lines (`meshflow:  30%`).
fn clean(case: &str, run: &Run) -> bool {
    assert!(!run.stderr.contains("panicked"), "{case}: panic: {}", run.stderr);
    let progress_line = |line: &str| line.starts_with("meshflow: ") && line.ends_with('%');
    match run.status.code() {
        Some(0) => true,
        Some(2) => {
            let lines: Vec<&str> = run.stderr.lines().filter(|line| !progress_line(line)).collect();
            assert!(
                lines.len() == 1 && lines[0].starts_with("meshflow: error: "),
                "{case}: exit 2 without one clean error line: {}",
                run.stderr
            );
            false
        }
        other => panic!("{case}: ended with {other:?} ({:?}): {}", run.status, run.stderr),
    }
}

fn check_json(case: &str, path: &Path) -> serde_json::Value {
    let run = meshflow(&["check", path.to_str().unwrap(), "--json"]);
    assert!(clean(case, &run), "{case}: check failed: {}", run.stderr);
    serde_json::from_str(&run.stdout).unwrap_or_else(|e| panic!("{case}: not JSON ({e}): {}", run.stdout))
}

fn write(name: &str, bytes: &[u8]) -> PathBuf {
    let path = dir().join(name);
    std::fs::File::create(&path).unwrap().write_all(bytes).unwrap();
    path
}

/// Peak resident memory of the largest child waited for so far, in bytes.
fn children_peak_bytes() -> u64 {
    // SAFETY: getrusage only writes the struct it is given.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    assert_eq!(unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut usage) }, 0);
    usage.ru_maxrss as u64 * 1024
}

/// A PNG chunk: length, type, data, CRC-32 of type and data.
fn png_chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend_from_slice(&(data.len() as u32).to_be_bytes());
    let start = out.len();
    out.extend_from_slice(kind);
    out.extend_from_slice(data);
    let mut crc = u32::MAX;
    for &byte in &out[start..] {
        crc ^= u32::from(byte);
        for _ in 0..8 {
            crc = if crc & 1 != 0 { (crc >> 1) ^ 0xEDB8_8320 } else { crc >> 1 };
        }
    }
    out.extend_from_slice(&(!crc).to_be_bytes());
}

/// A real PNG bomb: a valid `side`×`side` RGBA canvas, every pixel transparent, that decodes
/// in full (4 × side² bytes) from a file about 160 times smaller. Every scanline byte is zero
/// (filter 0, then zero pixels), so the deflate stream is written by hand, without a
/// compressor: one fixed-Huffman block, a literal 0, then "copy 258 bytes from distance 1"
/// codes of 13 bits each.
fn png_bomb(side: u32) -> Vec<u8> {
    let raw_len = u64::from(side) * (4 * u64::from(side) + 1);
    let mut bits = BitWriter::default();
    bits.put(1, 1); // BFINAL
    bits.put(1, 2); // BTYPE = 01, fixed Huffman
    // The literal 0 (code 00110000, 8 bits, sent most significant bit first).
    bits.put_reversed(0b0011_0000, 8);
    let mut left = raw_len - 1;
    while left > 0 {
        if left < 3 {
            // Too short for a copy: literal zeros.
            bits.put_reversed(0b0011_0000, 8);
            left -= 1;
            continue;
        }
        let run = left.min(258);
        let (code, extra_bits, extra) = length_code(run as u32);
        // Length codes 257-279 are 7 bits (0000000 + n), 280-287 are 8 bits (11000000 + n).
        if code <= 279 {
            bits.put_reversed(code - 256, 7);
        } else {
            bits.put_reversed(0b1100_0000 + (code - 280), 8);
        }
        bits.put(extra, extra_bits);
        bits.put_reversed(0, 5); // distance code 0: distance 1
        left -= run;
    }
    bits.put_reversed(0, 7); // end of block (256)
    let mut zlib = vec![0x78, 0x01];
    zlib.extend(bits.finish());
    // Adler-32 of `raw_len` zero bytes: a = 1, b = raw_len (mod 65521).
    let b = (raw_len % 65521) as u32;
    zlib.extend_from_slice(&((b << 16) | 1).to_be_bytes());
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut header = Vec::new();
    header.extend_from_slice(&side.to_be_bytes());
    header.extend_from_slice(&side.to_be_bytes());
    header.extend_from_slice(&[8, 6, 0, 0, 0]);
    png_chunk(&mut png, b"IHDR", &header);
    png_chunk(&mut png, b"IDAT", &zlib);
    png_chunk(&mut png, b"IEND", &[]);
    png
}

/// The deflate length code for a run of 3..=258 bytes: (code, extra bit count, extra value).
fn length_code(run: u32) -> (u32, u32, u32) {
    const BASE: [u32; 29] = [3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 15, 17, 19, 23, 27, 31, 35, 43, 51, 59, 67, 83, 99, 115, 131, 163, 195, 227, 258];
    const EXTRA: [u32; 29] = [0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 4, 4, 5, 5, 5, 5, 0];
    let i = BASE.iter().rposition(|&b| b <= run).unwrap();
    (257 + i as u32, EXTRA[i], run - BASE[i])
}

/// Deflate's bit order: values least significant bit first, Huffman codes most significant first.
#[derive(Default)]
struct BitWriter {
    bytes: Vec<u8>,
    acc: u64,
    count: u32,
}

impl BitWriter {
    fn put(&mut self, value: u32, bits: u32) {
        self.acc |= u64::from(value) << self.count;
        self.count += bits;
        while self.count >= 8 {
            self.bytes.push(self.acc as u8);
            self.acc >>= 8;
            self.count -= 8;
        }
    }
    fn put_reversed(&mut self, code: u32, bits: u32) {
        let reversed = (0..bits).fold(0, |r, i| r | ((code >> i) & 1) << (bits - 1 - i));
        self.put(reversed, bits);
    }
    fn finish(mut self) -> Vec<u8> {
        if self.count > 0 {
            self.bytes.push(self.acc as u8);
        }
        self.bytes
    }
}

/// A PNG whose header declares a `side`×`side` RGBA canvas and that has no pixel data.
fn png_declaring(side: u32) -> Vec<u8> {
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut header = Vec::new();
    header.extend_from_slice(&side.to_be_bytes());
    header.extend_from_slice(&side.to_be_bytes());
    header.extend_from_slice(&[8, 6, 0, 0, 0]);
    png_chunk(&mut png, b"IHDR", &header);
    png_chunk(&mut png, b"IDAT", &[0x78, 0x01]);
    png_chunk(&mut png, b"IEND", &[]);
    png
}

#[test]
fn hostile_inputs_end_cleanly_under_2_gib() {
    // --- check: quadratic pairs, a huge fan; exact counts in bounded memory -------------
    let copies = 6000u64;
    let mut obj = String::from("v 0 0 0\nv 1 0 0\nv 0 1 0\n");
    obj += &"f 1 2 3\n".repeat(copies as usize);
    let json = check_json("copies", &write("copies.obj", obj.as_bytes()));
    assert_eq!(json["self_intersecting_pairs"], copies * (copies - 1) / 2);
    assert_eq!(json["self_intersecting_faces"], copies);

    let stacked = 2000u64;
    let mut obj = String::new();
    for i in 0..stacked {
        let s = i as f64 * 1e-5;
        obj += &format!("v {s} 0 0\nv {} 0 0\nv {s} 1 0\n", 1.0 + s);
    }
    for i in 0..stacked {
        obj += &format!("f {} {} {}\n", 3 * i + 1, 3 * i + 2, 3 * i + 3);
    }
    let json = check_json("stacked", &write("stacked.obj", obj.as_bytes()));
    assert_eq!(json["self_intersecting_pairs"], stacked * (stacked - 1) / 2);

    let fan = 100_000u32;
    let mut obj = String::from("v 0 0 0.1\n");
    for i in 0..fan {
        let angle = i as f64 / fan as f64 * std::f64::consts::TAU;
        obj += &format!("v {:.9} {:.9} 0\n", angle.cos(), angle.sin());
    }
    for i in 0..fan {
        obj += &format!("f 1 {} {}\n", i + 2, (i + 1) % fan + 2);
    }
    let json = check_json("fan", &write("fan.obj", obj.as_bytes()));
    assert_eq!(json["self_intersecting_pairs"], 0);
    assert_eq!(json["non_manifold_vertices"], 0);

    // Listing the copies' 18 million pairs alone would take 144 MB.
    let peak = children_peak_bytes();
    let bound = (64 << 20) + 1024 * u64::from(fan);
    assert!(peak <= bound, "check peaked at {peak} bytes, over {bound}");

    // --- coordinates: NaN is an error, huge finite values are a result -----------------
    let tetra_faces = "f 1 3 2\nf 1 2 4\nf 2 3 4\nf 3 1 4\n";
    for (case, scale) in [("1e30", "1e30"), ("f32 max", "3.4e38"), ("NaN", "nan"), ("infinity", "inf")] {
        let obj = format!("v 0 0 0\nv {scale} 0 0\nv 0 {scale} 0\nv 0 0 {scale}\n{tetra_faces}");
        let run = meshflow(&["check", write("coords.obj", obj.as_bytes()).to_str().unwrap(), "--json"]);
        let finite = !matches!(scale, "nan" | "inf");
        assert_eq!(clean(case, &run), finite, "{case}: {}", run.stderr);
    }

    // --- headers declaring far more than the file holds --------------------------------
    let ply = b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\nproperty float x\n\
        property float y\nproperty float z\nelement face 4000000000\nproperty list uchar int vertex_indices\n\
        end_header\n\0\0\0\0";
    let mut stl = vec![0u8; 80];
    stl.extend_from_slice(&u32::MAX.to_le_bytes());
    stl.extend_from_slice(&[0u8; 50]);
    let npy_header = "{'descr': '<f4', 'fortran_order': False, 'shape': (1000000000000, 3), }";
    let mut npy = b"\x93NUMPY\x01\x00".to_vec();
    npy.extend_from_slice(&((npy_header.len() + 1) as u16).to_le_bytes());
    npy.extend_from_slice(npy_header.as_bytes());
    npy.push(b'\n');
    let huge_index = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4294967295\n";
    for (case, name, bytes) in [
        ("PLY header", "huge.ply", &ply[..]),
        ("STL count", "huge.stl", &stl[..]),
        ("OBJ index", "index.obj", huge_index.as_bytes()),
    ] {
        let run = meshflow(&["check", write(name, bytes).to_str().unwrap()]);
        assert!(!clean(case, &run), "{case} was accepted");
    }
    let out = dir().join("out.obj");
    let run = meshflow(&["reconstruct", write("huge.npy", &npy).to_str().unwrap(), "-o", out.to_str().unwrap()]);
    assert!(!clean("NPY shape", &run), "a header declaring 10^12 points was accepted");
    let run = meshflow(&["reconstruct", write("nan.xyz", b"0 0 0\nnan 1 2\n1 1 1\n0 1 0\n").to_str().unwrap(), "-o", out.to_str().unwrap()]);
    assert!(!clean("NaN points", &run), "NaN points were accepted");

    // --- images: a canvas declared far beyond the limit, truncated ---------------------
    for side in [20_000u32, u32::MAX >> 1] {
        let run = meshflow(&["image", write("bomb.png", &png_declaring(side)).to_str().unwrap(), "-o", out.to_str().unwrap()]);
        assert!(!clean("PNG canvas", &run), "a {side}² canvas was accepted");
        assert!(run.stderr.contains("canvas") || run.stderr.contains("decode"), "{}", run.stderr);
    }
    // A real bomb: 8000² RGBA (256 MB decoded) from a file of 1.6 MB. It decodes under the
    // decoder's limit, is downscaled, and is refused for what it shows: nothing.
    let bomb = png_bomb(8000);
    assert!(bomb.len() * 100 < 4 * 8000 * 8000, "{} bytes", bomb.len());
    let run = meshflow(&["image", write("real-bomb.png", &bomb).to_str().unwrap(), "-o", out.to_str().unwrap()]);
    assert!(!clean("PNG bomb", &run), "a transparent canvas was accepted");
    assert!(run.stderr.contains("transparent"), "{}", run.stderr);
    assert!(!out.exists(), "a failed run wrote its output");
}
