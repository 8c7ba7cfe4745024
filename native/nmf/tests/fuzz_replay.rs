//! The `decode_image` fuzz target's body (native/fuzz/bodies/decode_image.rs) as a normal
//! test, so that `cargo test` runs it without nightly or cargo-fuzz: over the committed corpus
//! in native/fuzz/regressions/decode_image/ (valid PNGs of every colour type, an empty mask,
//! canvases declared past the limit and cut short, a 4096² bomb of a few kilobytes) and over
//! 300 small PNGs and JPEGs encoded here from a fixed seed, each decoded as written and with
//! a few bytes overwritten.
#[path = "../../fuzz/bodies/decode_image.rs"]
mod decode_image;

use std::io::Cursor;

use meshflow_mesh::rng::SplitMix64;

#[test]
fn decode_image_corpus_and_seeds() {
    let corpus = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/regressions/decode_image");
    let mut replayed = 0;
    for entry in std::fs::read_dir(&corpus).expect("the committed corpus") {
        decode_image::run(&std::fs::read(entry.unwrap().path()).unwrap());
        replayed += 1;
    }
    assert!(replayed >= 8, "only {replayed} corpus files in {}", corpus.display());

    let mut rng = SplitMix64::new(0x1a6e_5eed);
    for round in 0..300 {
        let (width, height) = (1 + rng.below(40) as u32, 1 + rng.below(40) as u32);
        let pixels: Vec<u8> = (0..width * height * 4).map(|_| if rng.below(3) == 0 { 0 } else { rng.next_u64() as u8 }).collect();
        let rgba = image::RgbaImage::from_raw(width, height, pixels).unwrap();
        let mut bytes = Vec::new();
        let format = if round % 2 == 0 { image::ImageFormat::Png } else { image::ImageFormat::Jpeg };
        let encoded = if format == image::ImageFormat::Png {
            image::DynamicImage::ImageRgba8(rgba).write_to(&mut Cursor::new(&mut bytes), format)
        } else {
            image::DynamicImage::ImageRgba8(rgba).to_rgb8().write_to(&mut Cursor::new(&mut bytes), format)
        };
        encoded.expect("encode a small image");
        decode_image::run(&bytes);
        for _ in 0..1 + rng.below(4) {
            let at = rng.below(bytes.len());
            bytes[at] = rng.next_u64() as u8;
        }
        decode_image::run(&bytes);
        bytes.truncate(rng.below(bytes.len()));
        decode_image::run(&bytes);
    }
}
