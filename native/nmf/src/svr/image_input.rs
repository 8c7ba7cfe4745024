//! The single-view network's image input: a PNG or JPEG of any size (or pixels handed over
//! by Python) turned into the `[1, 3, H, W]` tensor the network was trained on.
//!
//! Steps, each for a reason:
//! - bounded memory whatever the file claims: the canvas the header declares is refused
//!   beyond [`MAX_IMAGE_PIXELS`] before anything is decoded, the decoder runs under explicit
//!   limits ([`MAX_DECODE_BYTES`]), and a large image is downscaled in its own integer
//!   format to [`MAX_WORKING_SIDE`] before the f32 conversion, which would otherwise ask
//!   for 16 bytes per pixel and more;
//! - decode with the `image` crate, format from the file's bytes (not its name); 16-bit,
//!   grayscale and palette images are converted to RGB(A), never rejected, and a JPEG's EXIF
//!   orientation is applied so a phone photo is upright;
//! - alpha, when the image has a real one (not every pixel opaque), is the object's mask: the
//!   pixels are composited onto the renders' background colour, and the crop is a square
//!   around the mask's bounding box that leaves the object filling the same share of the
//!   frame as in the training renders (they centre the shape);
//! - without a mask the crop is the largest centred square;
//! - the square is resampled to the network's input with a tent filter widened to the
//!   reduction factor (antialiased when shrinking, bilinear when enlarging, exactly the
//!   identity at 1:1); samples outside the image are the background colour.
//!
//! [`Preprocessing::AuthorsQuirks`] reproduces the authors' input pipeline (docs/nmf-single-view.md §2) on
//! top of that, for their `epoch_370` checkpoint: `normalize_imagenet` applied to an H×W×3
//! array normalises pixel *columns* 0–2 instead of the colour channels, and `.transpose(0,2)`
//! then hands the network a spatially transposed 3×W×H image.
use std::io::Cursor;
use std::path::Path;

use candle_core::{Device, Tensor};
use image::{DynamicImage, ImageDecoder, ImageReader};

use crate::error::{NmfError, Result};
use crate::svr::config::{Preprocessing, IMAGENET_MEAN, IMAGENET_STD};
use crate::svr::SvrModel;

/// Images smaller than this on either side are refused: they cannot show a shape.
pub const MIN_IMAGE_SIDE: usize = 8;
/// The largest canvas accepted, in pixels (64 Mpx, e.g. 8192×8192): a PNG of a few
/// kilobytes can declare a canvas of billions of pixels, and that is refused from its
/// header alone, before any pixel is decoded.
pub const MAX_IMAGE_PIXELS: u64 = 1 << 26;
/// The most memory the decoder may allocate (512 MiB: a 64 Mpx RGBA image at 8 bits, or a
/// 32 Mpx one at 16 bits).
pub const MAX_DECODE_BYTES: u64 = 512 << 20;
/// Decoded images with a longer side are downscaled to it (keeping their aspect and
/// their integer format) before the f32 conversion: the network's input is a few hundred
/// pixels, and 2048 still leaves a mask covering a tenth of the frame a few hundred.
pub const MAX_WORKING_SIDE: u32 = 2048;
/// Pixels with at least this alpha make up the mask's bounding box (antialiased fringes
/// below it do not widen the crop).
pub const MASK_ALPHA_THRESHOLD: f32 = 0.5;
/// Background colour the renders are made on, which transparent pixels are composited onto.
pub const DEFAULT_BACKGROUND: [f32; 3] = [1.0, 1.0, 1.0];
/// Share of the crop's side taken by the mask's longer side: the object's extent in a
/// centred training render.
pub const DEFAULT_OBJECT_FILL: f32 = 0.8;

/// How the image is framed into the network's input.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageInputOptions {
    /// The network's input `(height, width)`.
    pub size: (usize, usize),
    /// RGB in [0, 1] that transparent pixels are composited onto and the crop is padded with.
    pub background: [f32; 3],
    /// Share of the crop's side taken by the mask's longer side, in (0, 1].
    pub object_fill: f32,
    /// Plain `[1, 3, H, W]` in [0, 1], or the authors' two quirks on top.
    pub preprocessing: Preprocessing,
}

impl ImageInputOptions {
    pub fn new(size: (usize, usize)) -> Self {
        ImageInputOptions {
            size,
            background: DEFAULT_BACKGROUND,
            object_fill: DEFAULT_OBJECT_FILL,
            preprocessing: Preprocessing::Plain,
        }
    }

    /// What `model` was trained on: its input size, background and preprocessing.
    pub fn for_model(model: &SvrModel) -> Self {
        ImageInputOptions {
            size: model.input_size(),
            background: model.background(),
            object_fill: DEFAULT_OBJECT_FILL,
            preprocessing: model.preprocessing(),
        }
    }

    fn validate(&self) -> Result<()> {
        let (h, w) = self.size;
        if h == 0 || w == 0 {
            return Err(NmfError::Input(format!("the network's input size {h}×{w} is empty")));
        }
        if !self.background.iter().all(|c| (0.0..=1.0).contains(c)) {
            return Err(NmfError::Input(format!(
                "background colour {:?} must have channels in [0, 1]",
                self.background
            )));
        }
        if !(self.object_fill > 0.0 && self.object_fill <= 1.0) {
            return Err(NmfError::Input(format!("object_fill must be in (0, 1], got {}", self.object_fill)));
        }
        Ok(())
    }
}

/// A decoded image: RGB in [0, 1], row-major from the top row, with alpha when it has one.
#[derive(Debug, Clone, PartialEq)]
pub struct InputImage {
    width: usize,
    height: usize,
    rgb: Vec<[f32; 3]>,
    alpha: Option<Vec<f32>>,
}

impl InputImage {
    /// Reads and decodes a PNG or JPEG file.
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|source| NmfError::Io { path: path.to_path_buf(), source })?;
        Self::decode(&bytes, &path.display().to_string())
    }

    /// Decodes PNG or JPEG bytes; `name` is used in the error messages.
    pub fn decode(bytes: &[u8], name: &str) -> Result<Self> {
        if bytes.is_empty() {
            return Err(NmfError::Input(format!("{name} is an empty file, not an image")));
        }
        let reader = ImageReader::new(Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| NmfError::Input(format!("{name}: cannot read the image: {e}")))?;
        let format = match reader.format() {
            Some(format @ (image::ImageFormat::Png | image::ImageFormat::Jpeg)) => format,
            Some(other) => {
                return Err(NmfError::Input(format!("{name} is a {other:?} image; only PNG and JPEG are supported")))
            }
            None => return Err(NmfError::Input(format!("{name} is not an image (neither PNG nor JPEG)"))),
        };
        let decode_error =
            |e: image::ImageError| NmfError::Input(format!("{name}: cannot decode this {format:?} image: {e}"));
        let mut decoder = reader.into_decoder().map_err(decode_error)?;
        let (declared_width, declared_height) = decoder.dimensions();
        check_canvas(u64::from(declared_width), u64::from(declared_height), name)?;
        let mut limits = image::Limits::default();
        limits.max_image_width = Some(declared_width);
        limits.max_image_height = Some(declared_height);
        limits.max_alloc = Some(MAX_DECODE_BYTES);
        decoder.set_limits(limits).map_err(decode_error)?;
        let orientation = decoder.orientation().map_err(decode_error)?;
        let mut decoded = DynamicImage::from_decoder(decoder).map_err(decode_error)?;
        decoded.apply_orientation(orientation);
        check_size(decoded.width() as usize, decoded.height() as usize, name)?;
        if decoded.width().max(decoded.height()) > MAX_WORKING_SIDE {
            // Triangle: the same tent filter the final resampling uses, in u8/u16.
            decoded = decoded.resize(MAX_WORKING_SIDE, MAX_WORKING_SIDE, image::imageops::FilterType::Triangle);
        }
        let (width, height) = (decoded.width() as usize, decoded.height() as usize);
        check_size(width, height, name)?;
        let has_alpha = decoded.color().has_alpha();
        // Every bit depth and colour type (gray, gray+alpha, palette, 16-bit) to RGBA f32 in [0, 1].
        let rgba = decoded.into_rgba32f();
        let pixels: Vec<[f32; 4]> = rgba.pixels().map(|p| p.0).collect();
        Self::from_rgba(width, height, &pixels, has_alpha, name)
    }

    /// An image from interleaved channels in [0, 1], row-major from the top row: 1 (gray),
    /// 2 (gray + alpha), 3 (RGB) or 4 (RGBA). Values above 1 (HDR) are clipped; NaN is refused.
    pub fn from_channels(width: usize, height: usize, channels: usize, data: &[f32], name: &str) -> Result<Self> {
        check_canvas(width as u64, height as u64, name)?;
        check_size(width, height, name)?;
        if !(1..=4).contains(&channels) {
            return Err(NmfError::Input(format!("{name} has {channels} channels; 1, 2, 3 or 4 are supported")));
        }
        let expected = width * height * channels;
        if data.len() != expected {
            return Err(NmfError::Input(format!(
                "{name}: {} values for {width}×{height}×{channels} (expected {expected})",
                data.len()
            )));
        }
        let pixels: Vec<[f32; 4]> = data
            .chunks_exact(channels)
            .map(|c| match channels {
                1 => [c[0], c[0], c[0], 1.0],
                2 => [c[0], c[0], c[0], c[1]],
                3 => [c[0], c[1], c[2], 1.0],
                _ => [c[0], c[1], c[2], c[3]],
            })
            .collect();
        Self::from_rgba(width, height, &pixels, channels == 2 || channels == 4, name)
    }

    fn from_rgba(width: usize, height: usize, pixels: &[[f32; 4]], has_alpha: bool, name: &str) -> Result<Self> {
        if let Some(i) = pixels.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
            return Err(NmfError::Input(format!(
                "{name}: pixel ({}, {}) has a non-finite value {:?}",
                i % width,
                i / width,
                pixels[i]
            )));
        }
        let clip = |c: f32| c.clamp(0.0, 1.0);
        let rgb = pixels.iter().map(|p| [clip(p[0]), clip(p[1]), clip(p[2])]).collect();
        let alpha = has_alpha.then(|| pixels.iter().map(|p| clip(p[3])).collect::<Vec<f32>>());
        // An alpha channel in which every pixel is opaque carries no mask.
        let alpha = alpha.filter(|a| a.iter().any(|&v| v < 1.0));
        Ok(InputImage { width, height, rgb, alpha })
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    /// Whether the image has a mask (an alpha channel that is not opaque everywhere).
    pub fn has_mask(&self) -> bool {
        self.alpha.is_some()
    }

    /// RGB of pixel (x, y) counted from the top-left corner, before compositing.
    pub fn rgb(&self, x: usize, y: usize) -> [f32; 3] {
        self.rgb[y * self.width + x]
    }

    /// Writes the image as an 8-bit PNG (RGBA when it has a mask, else RGB): for pipelines
    /// that hand images on, and for tests that need an image file.
    pub fn write_png(&self, path: &Path) -> Result<()> {
        let byte = |v: f32| (v * 255.0).round() as u8;
        let (w, h) = (self.width as u32, self.height as u32);
        let saved = match &self.alpha {
            Some(alpha) => {
                let data = self.rgb.iter().zip(alpha).flat_map(|(c, &a)| [byte(c[0]), byte(c[1]), byte(c[2]), byte(a)]);
                image::RgbaImage::from_raw(w, h, data.collect())
                    .map(|i| i.save_with_format(path, image::ImageFormat::Png))
            }
            None => {
                let data = self.rgb.iter().flat_map(|c| c.map(byte));
                image::RgbImage::from_raw(w, h, data.collect())
                    .map(|i| i.save_with_format(path, image::ImageFormat::Png))
            }
        };
        match saved {
            Some(Ok(())) => Ok(()),
            Some(Err(e)) => {
                Err(NmfError::Write { path: path.to_path_buf(), source: std::io::Error::other(e.to_string()) })
            }
            None => unreachable!("the pixel buffer always matches the image size"),
        }
    }
}

/// Refuses a canvas of more than [`MAX_IMAGE_PIXELS`], naming its size.
fn check_canvas(width: u64, height: u64, name: &str) -> Result<()> {
    if width.saturating_mul(height) > MAX_IMAGE_PIXELS {
        return Err(NmfError::Input(format!(
            "{name} declares a {width}×{height} canvas, more than the {} megapixels meshflow accepts; \
             scale the image down first",
            MAX_IMAGE_PIXELS >> 20
        )));
    }
    Ok(())
}

fn check_size(width: usize, height: usize, name: &str) -> Result<()> {
    if width == 0 || height == 0 {
        return Err(NmfError::Input(format!("{name} is an empty image ({width}×{height} pixels)")));
    }
    if width < MIN_IMAGE_SIDE || height < MIN_IMAGE_SIDE {
        return Err(NmfError::Input(format!(
            "{name} is only {width}×{height} pixels: too small to show a shape (at least \
             {MIN_IMAGE_SIDE}×{MIN_IMAGE_SIDE} is needed)"
        )));
    }
    Ok(())
}

/// Where the network's input came from in the image, for reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Framing {
    /// True when the crop follows the alpha mask, false for the centred square.
    pub masked: bool,
    /// The square crop in image pixels: left, top (may be negative: padded) and side.
    pub crop_left: f64,
    pub crop_top: f64,
    pub crop_side: f64,
}

/// The network's input and how it was framed.
#[derive(Debug, Clone)]
pub struct PreparedImage {
    /// `[1, 3, H, W]` f32 (`[1, 3, W, H]` under [`Preprocessing::AuthorsQuirks`]).
    pub tensor: Tensor,
    pub framing: Framing,
}

/// Frames, composites and resamples `image` into the network's input tensor.
pub fn prepare(image: &InputImage, options: &ImageInputOptions) -> Result<PreparedImage> {
    options.validate()?;
    let framing = frame(image, options)?;
    let (out_h, out_w) = options.size;
    // Square crop to a possibly non-square input: the crop's aspect follows the input's.
    let (extent_x, extent_y) = if out_w >= out_h {
        (framing.crop_side, framing.crop_side * out_h as f64 / out_w as f64)
    } else {
        (framing.crop_side * out_w as f64 / out_h as f64, framing.crop_side)
    };
    let left = framing.crop_left + (framing.crop_side - extent_x) / 2.0;
    let top = framing.crop_top + (framing.crop_side - extent_y) / 2.0;
    let pixels = resample(image, options.background, (left, top, extent_x, extent_y), (out_w, out_h));
    let tensor = match options.preprocessing {
        Preprocessing::Plain => to_chw(&pixels, out_h, out_w)?,
        Preprocessing::AuthorsQuirks => official_tensor(pixels, out_h, out_w)?,
    };
    Ok(PreparedImage { tensor, framing })
}

/// The square crop: around the mask's bounding box when there is a mask, else centred.
fn frame(image: &InputImage, options: &ImageInputOptions) -> Result<Framing> {
    let (w, h) = (image.width as f64, image.height as f64);
    let Some(alpha) = &image.alpha else {
        let side = w.min(h);
        return Ok(Framing { masked: false, crop_left: (w - side) / 2.0, crop_top: (h - side) / 2.0, crop_side: side });
    };
    let max_alpha = alpha.iter().copied().fold(0.0f32, f32::max);
    if max_alpha == 0.0 {
        return Err(NmfError::Input(
            "the image is fully transparent: its alpha channel masks out every pixel, so there is no object to reconstruct"
                .into(),
        ));
    }
    // Faint images (no pixel reaches the threshold) still frame whatever is not transparent.
    let threshold = if max_alpha >= MASK_ALPHA_THRESHOLD { MASK_ALPHA_THRESHOLD } else { f32::MIN_POSITIVE };
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0usize, 0usize);
    for (i, &a) in alpha.iter().enumerate() {
        if a >= threshold {
            let (x, y) = (i % image.width, i / image.width);
            x0 = x0.min(x);
            x1 = x1.max(x + 1);
            y0 = y0.min(y);
            y1 = y1.max(y + 1);
        }
    }
    let (bw, bh) = ((x1 - x0) as f64, (y1 - y0) as f64);
    let side = bw.max(bh) / options.object_fill as f64;
    let (cx, cy) = ((x0 + x1) as f64 / 2.0, (y0 + y1) as f64 / 2.0);
    Ok(Framing { masked: true, crop_left: cx - side / 2.0, crop_top: cy - side / 2.0, crop_side: side })
}

/// One output sample's source pixels: indices `first..first + weights.len()` and their
/// normalised weights. An out-of-range index is the nearest edge pixel when the sample's
/// centre lies on the image (so a crop of the whole image keeps its borders), and the
/// background when it lies off the image (padding).
struct Taps {
    first: isize,
    weights: Vec<f32>,
    on_image: bool,
}

impl Taps {
    /// The source index of tap `k`, or `None` for background.
    fn source(&self, k: usize, len: usize) -> Option<usize> {
        let j = self.first + k as isize;
        if j >= 0 && (j as usize) < len {
            Some(j as usize)
        } else if self.on_image {
            Some(j.clamp(0, len as isize - 1) as usize)
        } else {
            None
        }
    }
}

/// Tent filter taps for `out_len` samples spanning `[start, start + extent)` of `len` source pixels.
fn taps(out_len: usize, start: f64, extent: f64, len: usize) -> Vec<Taps> {
    let step = extent / out_len as f64;
    let support = step.max(1.0);
    (0..out_len)
        .map(|i| {
            let centre = start + (i as f64 + 0.5) * step;
            let on_image = centre >= 0.0 && centre < len as f64;
            let first = (centre - support - 0.5).floor() as isize + 1;
            let last = (centre + support - 0.5).ceil() as isize - 1;
            let mut weights: Vec<f32> =
                (first..=last).map(|j| (1.0 - ((j as f64 + 0.5) - centre).abs() / support).max(0.0) as f32).collect();
            let sum: f32 = weights.iter().sum();
            if sum > 0.0 {
                weights.iter_mut().for_each(|w| *w /= sum);
            } else {
                // A sample exactly between pixels at the filter's edge: nearest pixel.
                weights = vec![1.0];
                return Taps { first: centre.floor() as isize, weights, on_image };
            }
            Taps { first, weights, on_image }
        })
        .collect()
}

/// The crop `(left, top, width, height)` resampled to `out_w × out_h` RGB, composited onto
/// `background` (and padded with it outside the image).
fn resample(
    image: &InputImage,
    background: [f32; 3],
    (left, top, extent_x, extent_y): (f64, f64, f64, f64),
    (out_w, out_h): (usize, usize),
) -> Vec<[f32; 3]> {
    let composite = |i: usize| -> [f32; 3] {
        let c = image.rgb[i];
        match &image.alpha {
            Some(alpha) => {
                let a = alpha[i];
                [0, 1, 2].map(|k| c[k] * a + background[k] * (1.0 - a))
            }
            None => c,
        }
    };
    let columns = taps(out_w, left, extent_x, image.width);
    let rows = taps(out_h, top, extent_y, image.height);
    // Horizontal pass over every source row any output row needs.
    let needed = rows.iter().flat_map(|t| (0..t.weights.len()).filter_map(|k| t.source(k, image.height)));
    let (needed_first, needed_end) = needed.fold((usize::MAX, 0), |(lo, hi), y| (lo.min(y), hi.max(y + 1)));
    let mut horizontal: Vec<Vec<[f32; 3]>> = Vec::with_capacity(needed_end.saturating_sub(needed_first));
    for y in needed_first..needed_end {
        let row: Vec<[f32; 3]> = columns
            .iter()
            .map(|t| {
                let mut acc = [0.0f32; 3];
                for (k, &w) in t.weights.iter().enumerate() {
                    let c = t.source(k, image.width).map_or(background, |x| composite(y * image.width + x));
                    (0..3).for_each(|ch| acc[ch] += w * c[ch]);
                }
                acc
            })
            .collect();
        horizontal.push(row);
    }
    let mut out = Vec::with_capacity(out_w * out_h);
    for t in &rows {
        for x in 0..out_w {
            let mut acc = [0.0f32; 3];
            for (k, &w) in t.weights.iter().enumerate() {
                let c = t.source(k, image.height).map_or(background, |y| horizontal[y - needed_first][x]);
                (0..3).for_each(|ch| acc[ch] += w * c[ch]);
            }
            out.push(acc.map(|v| v.clamp(0.0, 1.0)));
        }
    }
    out
}

/// Row-major RGB pixels to `[1, 3, H, W]`.
fn to_chw(pixels: &[[f32; 3]], h: usize, w: usize) -> Result<Tensor> {
    let mut planar = vec![0.0f32; 3 * h * w];
    for (i, p) in pixels.iter().enumerate() {
        for c in 0..3 {
            planar[c * h * w + i] = p[c];
        }
    }
    Ok(Tensor::from_vec(planar, (1, 3, h, w), &Device::Cpu)?)
}

/// The authors' `normalize_imagenet(img).transpose(0, 2)` on an H×W×3 array: pixel columns
/// 0–2 (all rows, all channels) are shifted and scaled by the ImageNet statistics of
/// "channel" 0–2, then the array becomes 3×W×H, element `[c, x, y]` = pixel `(x, y)`'s channel c.
fn official_tensor(mut pixels: Vec<[f32; 3]>, h: usize, w: usize) -> Result<Tensor> {
    for y in 0..h {
        for x in 0..w.min(3) {
            pixels[y * w + x] = pixels[y * w + x].map(|v| (v - IMAGENET_MEAN[x]) / IMAGENET_STD[x]);
        }
    }
    let mut planar = vec![0.0f32; 3 * w * h];
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                planar[c * w * h + x * h + y] = pixels[y * w + x][c];
            }
        }
    }
    Ok(Tensor::from_vec(planar, (1, 3, w, h), &Device::Cpu)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{ImageBuffer, Luma, LumaA, Rgb, Rgba};

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("meshflow-image-input-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    fn options(side: usize) -> ImageInputOptions {
        ImageInputOptions::new((side, side))
    }

    /// `[3][H][W]` values of a `[1, 3, H, W]` tensor.
    fn planes(t: &Tensor) -> Vec<Vec<Vec<f32>>> {
        t.squeeze(0).unwrap().to_vec3::<f32>().unwrap()
    }

    fn input_error(result: Result<impl std::fmt::Debug>) -> String {
        match result {
            Err(NmfError::Input(message)) => message,
            other => panic!("expected an input error, got {other:?}"),
        }
    }

    #[test]
    fn an_rgb_png_at_the_input_size_passes_through_unchanged() {
        let path = scratch("gradient.png");
        ImageBuffer::from_fn(16, 16, |x, y| Rgb([(x * 16) as u8, (y * 16) as u8, 77u8])).save(&path).unwrap();
        let image = InputImage::read(&path).unwrap();
        assert!(!image.has_mask());
        let prepared = prepare(&image, &options(16)).unwrap();
        assert_eq!(prepared.tensor.dims(), &[1, 3, 16, 16]);
        assert!(!prepared.framing.masked);
        let p = planes(&prepared.tensor);
        for y in 0..16 {
            for x in 0..16 {
                assert!((p[0][y][x] - (x * 16) as f32 / 255.0).abs() < 1e-6, "red at ({x},{y})");
                assert!((p[1][y][x] - (y * 16) as f32 / 255.0).abs() < 1e-6, "green at ({x},{y})");
                assert!((p[2][y][x] - 77.0 / 255.0).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn sixteen_bit_and_grayscale_pngs_are_converted() {
        // 16-bit grayscale: the value is spread to all three channels at full precision.
        let path = scratch("gray16.png");
        ImageBuffer::from_fn(20, 10, |x, _| Luma([(x as u16) * 3000])).save(&path).unwrap();
        let image = InputImage::read(&path).unwrap();
        assert_eq!((image.width(), image.height()), (20, 10));
        assert!((image.rgb(5, 3)[0] - 15000.0 / 65535.0).abs() < 1e-6);
        assert_eq!(image.rgb(5, 3)[0], image.rgb(5, 3)[2]);
        // Wider than tall: the centred 10×10 square, columns 5..15.
        let p = planes(&prepare(&image, &options(10)).unwrap().tensor);
        assert!((p[1][0][0] - 15000.0 / 65535.0).abs() < 1e-6 && (p[2][9][9] - 42000.0 / 65535.0).abs() < 1e-6);

        // 8-bit grayscale with alpha: the alpha is the mask.
        let path = scratch("gray_alpha.png");
        ImageBuffer::from_fn(12, 12, |x, y| {
            LumaA([100u8, if (4..8).contains(&x) && (4..8).contains(&y) { 255 } else { 0 }])
        })
        .save(&path)
        .unwrap();
        let image = InputImage::read(&path).unwrap();
        assert!(image.has_mask());
        let prepared = prepare(&image, &options(12)).unwrap();
        assert!(prepared.framing.masked);

        // 16-bit RGBA.
        let path = scratch("rgba16.png");
        ImageBuffer::from_fn(9, 9, |_, _| Rgba([65535u16, 0, 32768, 65535])).save(&path).unwrap();
        let image = InputImage::read(&path).unwrap();
        assert!(!image.has_mask(), "an opaque alpha channel is no mask");
        assert!((image.rgb(0, 0)[2] - 32768.0 / 65535.0).abs() < 1e-6);
    }

    #[test]
    fn palette_pngs_are_expanded() {
        let path = scratch("palette.png");
        {
            let file = std::fs::File::create(&path).unwrap();
            let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), 8, 8);
            encoder.set_color(png::ColorType::Indexed);
            encoder.set_depth(png::BitDepth::Eight);
            encoder.set_palette(vec![255, 0, 0, 0, 0, 255]);
            // Index 1 (blue) is opaque, index 0 (red) transparent.
            encoder.set_trns(vec![0u8, 255]);
            let mut writer = encoder.write_header().unwrap();
            let data: Vec<u8> = (0..64).map(|i| u8::from(i % 8 >= 4)).collect();
            writer.write_image_data(&data).unwrap();
        }
        let image = InputImage::read(&path).unwrap();
        assert!(image.has_mask());
        assert_eq!(image.rgb(6, 2), [0.0, 0.0, 1.0]);
        let prepared = prepare(&image, &options(8)).unwrap();
        // The mask is the right half (x 4..8): the crop centres on it.
        assert!(
            prepared.framing.masked
                && (prepared.framing.crop_left + prepared.framing.crop_side / 2.0 - 6.0).abs() < 1e-9
        );
    }

    #[test]
    fn alpha_composites_onto_the_background_and_crops_to_the_mask() {
        // A red 10×10 square at (30..40, 50..60) on a transparent 100×80 canvas.
        let path = scratch("masked.png");
        ImageBuffer::from_fn(100, 80, |x, y| {
            if (30..40).contains(&x) && (50..60).contains(&y) {
                Rgba([255u8, 0, 0, 255])
            } else {
                Rgba([0, 255, 0, 0])
            }
        })
        .save(&path)
        .unwrap();
        let image = InputImage::read(&path).unwrap();
        let mut opts = options(20);
        opts.object_fill = 0.5;
        let prepared = prepare(&image, &opts).unwrap();
        let f = prepared.framing;
        assert!(f.masked);
        assert_eq!((f.crop_side, f.crop_left, f.crop_top), (20.0, 25.0, 45.0));
        let p = planes(&prepared.tensor);
        // Centre: the red square. Corners: the white background, never the hidden green.
        assert_eq!([p[0][10][10], p[1][10][10], p[2][10][10]], [1.0, 0.0, 0.0]);
        for (y, x) in [(0, 0), (0, 19), (19, 0), (19, 19)] {
            assert_eq!([p[0][y][x], p[1][y][x], p[2][y][x]], [1.0, 1.0, 1.0], "({x},{y})");
        }
        // The square spans 10 of the crop's 20 pixels: half the side, as asked.
        let red_columns = (0..20).filter(|&x| p[1][10][x] < 0.5).count();
        assert_eq!(red_columns, 10);

        // A mask touching the border pads with the background instead of shifting the object.
        let path = scratch("corner.png");
        ImageBuffer::from_fn(40, 40, |x, y| if x < 10 && y < 10 { Rgba([0u8, 0, 0, 255]) } else { Rgba([0, 0, 0, 0]) })
            .save(&path)
            .unwrap();
        let prepared = prepare(&InputImage::read(&path).unwrap(), &options(20)).unwrap();
        assert!(prepared.framing.crop_left < 0.0 && prepared.framing.crop_top < 0.0);
        let p = planes(&prepared.tensor);
        assert_eq!(p[0][10][10], 0.0, "the object stays centred");
        assert_eq!(p[0][0][0], 1.0, "padding is background");
    }

    #[test]
    fn large_images_shrink_smoothly_and_small_ones_grow() {
        // A 400×300 half-black, half-white photo-like JPEG shrinks to 16×16: the centred
        // 300×300 square, black on the left half.
        let path = scratch("photo.jpg");
        ImageBuffer::from_fn(400, 300, |x, _| if x < 200 { Rgb([0u8, 0, 0]) } else { Rgb([255, 255, 255]) })
            .save(&path)
            .unwrap();
        let image = InputImage::read(&path).unwrap();
        let p = planes(&prepare(&image, &options(16)).unwrap().tensor);
        assert!(p[0][8][2] < 0.05 && p[0][8][13] > 0.95, "{} {}", p[0][8][2], p[0][8][13]);
        // Grown 10 → 137, values stay in [0, 1] and the mean is kept.
        let small =
            InputImage::from_channels(10, 10, 1, &(0..100).map(|i| (i % 10) as f32 / 9.0).collect::<Vec<_>>(), "small")
                .unwrap();
        let t = prepare(&small, &options(137)).unwrap().tensor;
        assert_eq!(t.dims(), &[1, 3, 137, 137]);
        let values = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!(values.iter().all(|v| (0.0..=1.0).contains(v)));
        let mean = values.iter().sum::<f32>() / values.len() as f32;
        assert!((mean - 0.5).abs() < 0.02, "{mean}");
    }

    #[test]
    fn official_quirks_transpose_and_normalise_pixel_columns() {
        // Distinct values per pixel and channel, at the input size (no resampling).
        let (w, h) = (9usize, 8usize);
        let data: Vec<f32> = (0..w * h * 3).map(|i| (i % 251) as f32 / 250.0).collect();
        let image = InputImage::from_channels(w, h, 3, &data, "test").unwrap();
        let mut opts = ImageInputOptions::new((h, w));
        let plain = planes(&prepare(&image, &opts).unwrap().tensor);
        opts.preprocessing = Preprocessing::AuthorsQuirks;
        let official = prepare(&image, &opts).unwrap().tensor;
        assert_eq!(official.dims(), &[1, 3, w, h], "3×W×H");
        let official = planes(&official);
        for y in 0..h {
            for x in 0..w {
                for c in 0..3 {
                    let v = plain[c][y][x];
                    let expected = if x < 3 { (v - IMAGENET_MEAN[x]) / IMAGENET_STD[x] } else { v };
                    assert!((official[c][x][y] - expected).abs() < 1e-6, "c {c} x {x} y {y}");
                }
            }
        }
    }

    #[test]
    fn written_pngs_read_back() {
        let data: Vec<f32> = (0..10 * 9 * 4)
            .map(|i| if i % 4 == 3 { (i % 3 * 100) as f32 / 255.0 } else { (i % 256) as f32 / 255.0 })
            .collect();
        let image = InputImage::from_channels(10, 9, 4, &data, "test").unwrap();
        let path = scratch("roundtrip.png");
        image.write_png(&path).unwrap();
        assert_eq!(InputImage::read(&path).unwrap(), image);
    }

    #[test]
    fn bad_images_get_clear_errors() {
        let path = scratch("not_an_image.png");
        std::fs::write(&path, b"this is a text file").unwrap();
        let message = input_error(InputImage::read(&path));
        assert!(message.contains("not_an_image.png") && message.contains("not an image"), "{message}");

        let path = scratch("empty.png");
        std::fs::write(&path, b"").unwrap();
        assert!(input_error(InputImage::read(&path)).contains("empty file"));

        let path = scratch("truncated.png");
        ImageBuffer::from_fn(32, 32, |x, y| Rgb([x as u8, y as u8, 0u8])).save(&path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let message = input_error(InputImage::read(&path));
        assert!(message.contains("cannot decode this Png image"), "{message}");

        let path = scratch("one_pixel.png");
        ImageBuffer::from_pixel(1, 1, Rgb([1u8, 2, 3])).save(&path).unwrap();
        let message = input_error(InputImage::read(&path));
        assert!(message.contains("1×1") && message.contains("too small"), "{message}");

        assert!(input_error(InputImage::from_channels(0, 5, 3, &[], "array")).contains("empty image"));
        assert!(input_error(InputImage::from_channels(9, 9, 5, &[0.0; 405], "array")).contains("5 channels"));
        assert!(input_error(InputImage::from_channels(9, 9, 3, &[0.0; 10], "array")).contains("expected 243"));
        let mut nan = vec![0.5f32; 9 * 9 * 3];
        nan[3 * (9 * 2 + 4) + 1] = f32::NAN;
        assert!(input_error(InputImage::from_channels(9, 9, 3, &nan, "array")).contains("pixel (4, 2)"));

        let path = scratch("transparent.png");
        ImageBuffer::from_pixel(16, 16, Rgba([10u8, 20, 30, 0])).save(&path).unwrap();
        let image = InputImage::read(&path).unwrap();
        assert!(input_error(prepare(&image, &options(16))).contains("fully transparent"));

        let path = scratch("missing.png");
        assert!(matches!(InputImage::read(&path), Err(NmfError::Io { .. })));
    }
}
