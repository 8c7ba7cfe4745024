//! Single-view reconstruction (docs/nmf-single-view.md): one image in, a point
//! cloud out, which the point-cloud NMF ([`crate::reconstruct`]) turns into a certified mesh.
//!
//! Two networks share one front ([`SvrModel`]):
//! - this project's small model ([`SvrConfig::small`]): a 4-layer strided CNN
//!   ([`image_encoder::SmallEncoder`]) trained here on 2 CPU cores;
//! - the authors' `PointsSVR` layout ([`SvrConfig::authors`]): a torchvision ResNet-18
//!   ([`image_encoder::ResNet18`], `encoder.*` keys, BatchNorm in eval mode) whose 1000
//!   logits feed `decoder.{0,2,4}` (1000→2000→2000→3072), loaded from their torch checkpoint.
//!
//! Both end in the same [`point_decoder::PointDecoder`] and centre the predicted points.
//!
//! Contract with the image front (`image_input.rs`):
//! 1. decode the file, composite alpha over [`SvrModel::background`], resize/crop to
//!    [`SvrModel::input_size`] (137×137), scale to [0, 1] → `[1, 3, H, W]` f32;
//! 2. if [`SvrModel::preprocessing`] is [`Preprocessing::AuthorsQuirks`], apply the
//!    authors' two quirks ([`Preprocessing`] documents them) to that tensor;
//! 3. call [`SvrModel::predict_points`]: points centred at the origin in the unit-sphere
//!    frame of the training data, ready for `reconstruct` (which re-normalises anyway).
pub mod config;
pub mod image_input;
pub mod image_encoder;
pub mod model;
pub mod point_decoder;
pub mod train;
pub mod reconstruct_image;


pub use config::{EncoderConfig, Preprocessing, SvrConfig};
pub use model::SvrModel;

/// Input size of every SVR network here: the 3D-R2N2 renders' native 137×137 (no resize).
pub const INPUT_SIZE: (usize, usize) = (137, 137);
