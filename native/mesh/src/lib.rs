//! meshflow-mesh: the geometry core of meshflow.
//!
//! Plain modules, one concept each: [`mesh`] holds the data types, [`io`] reads and
//! writes files, [`icosphere`] builds templates, [`check`] tells whether a mesh is
//! manifold and soft-body ready, [`bvh`] and [`predicates`] make that check fast and exact,
//! [`kdtree`] answers nearest-point queries, [`wrap`] builds a closed template from a cloud.
pub mod bvh;
pub mod check;
pub mod error;
pub mod icosphere;
pub mod io;
pub mod kdtree;
pub mod mesh;
pub mod metrics;
pub mod predicates;
pub mod progress;
pub mod refine;
pub mod rings;
pub mod rng;
pub mod sample;
pub mod smooth;
pub mod surface;
pub mod thinning;
pub mod triangle_intersection;
pub mod weld;
pub mod wrap;

pub use error::{MeshError, Result};
pub use glam::Vec3;
pub use mesh::{Mesh, PointCloud};
