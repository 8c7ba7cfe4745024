//! The seedable generator training draws from: the mesh core's splitmix64, whose one-`u64`
//! state a checkpoint stores.
pub use meshflow_mesh::rng::SplitMix64;
