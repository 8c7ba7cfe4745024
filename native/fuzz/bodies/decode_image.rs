//! The body of the `decode_image` fuzz target, shared with the replay test that runs it in
//! `cargo test` (native/nmf/tests/fuzz_replay.rs): the image path a user's file takes
//! (`InputImage::decode` under its canvas and decoder limits, the downscale, then `prepare`
//! into the network's input, plain and with the authors' quirks) must give an image within
//! the documented sides and a finite tensor of the asked shape, or a clean error, on any bytes.
use meshflow_nmf::svr::image_input::{prepare, ImageInputOptions, InputImage, MAX_WORKING_SIDE, MIN_IMAGE_SIDE};
use meshflow_nmf::svr::Preprocessing;

pub fn run(data: &[u8]) {
    let Ok(image) = InputImage::decode(data, "fuzz input") else { return };
    let side = |s: usize| (MIN_IMAGE_SIDE..=MAX_WORKING_SIDE as usize).contains(&s);
    assert!(side(image.width()) && side(image.height()), "{}x{} outside the working sides", image.width(), image.height());
    for (preprocessing, shape) in [(Preprocessing::Plain, [1, 3, 24, 32]), (Preprocessing::AuthorsQuirks, [1, 3, 32, 24])] {
        let options = ImageInputOptions { preprocessing, ..ImageInputOptions::new((24, 32)) };
        // An image whose mask is empty is a clean error; anything else frames.
        let Ok(prepared) = prepare(&image, &options) else { continue };
        assert_eq!(prepared.tensor.dims(), shape);
        let values = prepared.tensor.flatten_all().and_then(|t| t.to_vec1::<f32>()).expect("an f32 tensor");
        assert!(values.iter().all(|v| v.is_finite()), "a non-finite input value");
        let f = prepared.framing;
        assert!(f.crop_side > 0.0 && f.crop_side.is_finite() && f.crop_left.is_finite() && f.crop_top.is_finite());
    }
}
