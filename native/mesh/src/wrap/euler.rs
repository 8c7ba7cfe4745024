//! The genus of a closed shape on the grid without extracting its surface: the summed
//! genus of the shells that [`super::tetra::extract`] would return for the same field.
//!
//! Why it is exact: the marching-tetrahedra surface of `values > 0` on the Freudenthal
//! split bounds a region that deformation-retracts (tetrahedron by tetrahedron, linear
//! interpolation) onto `K`, the subcomplex of the split spanned by the inside nodes (every
//! simplex whose corners are all inside). For a compact 3-manifold `M` with boundary,
//! `χ(∂M) = 2 χ(M)`; with `c` components and no cavities (the closing fills them) each
//! component has one boundary shell, so `Σ (2 − 2 gᵢ) = 2 χ(K)` and the summed genus is
//! `c − χ(K)`. A cavity would count once per cavity less; the closing leaves none.
//!
//! `χ(K) = V − E + F − T` counts each simplex once, at its lowest corner `v`: the
//! Freudenthal simplices at `v` are the chains `∅ ⊂ S₁ ⊂ S₂ ⊂ …` of axis subsets, corners
//! `v + e(Sᵢ)`, so 7 edges, 12 triangles and 6 tetrahedra per node. The cost is one pass
//! over the nodes plus a flood fill for `c`: tens of milliseconds where extracting and
//! measuring the surface takes hundreds.
use super::grid::Grid;

/// The nonempty axis subsets as bit masks (bit 0 = +x, 1 = +y, 2 = +z).
const SUBSETS: [u8; 7] = [0b001, 0b010, 0b100, 0b011, 0b101, 0b110, 0b111];

/// Components and summed genus of `values > 0`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Topology {
    pub components: usize,
    pub genus: i64,
}

/// The topology of the inside `values > 0` (see the module documentation). Nodes on
/// the grid's border are expected outside (the grid's margin makes them so).
pub fn topology(grid: &Grid, values: &[f32]) -> Topology {
    let [nx, ny, _] = grid.dims;
    let inside: Vec<bool> = values.iter().map(|&v| v > 0.0).collect();
    let offset = |mask: u8| (mask & 1) as usize + nx * (((mask >> 1) & 1) as usize + ny * ((mask >> 2) & 1) as usize);
    let offsets: [usize; 8] = std::array::from_fn(|m| offset(m as u8));
    let mut chi: i64 = 0;
    for (node, _) in inside.iter().enumerate().filter(|(_, &b)| b) {
        let [i, j, k] = grid.coords(node);
        // The cube above `node` must exist for its simplices; border nodes are outside.
        if i + 1 >= grid.dims[0] || j + 1 >= grid.dims[1] || k + 1 >= grid.dims[2] {
            chi += 1;
            continue;
        }
        let corner = |m: u8| inside[node + offsets[m as usize]];
        chi += 1;
        for &s in &SUBSETS {
            if corner(s) {
                chi -= 1;
            }
        }
        for &b in &SUBSETS {
            if !corner(b) {
                continue;
            }
            // Triangles v, v+A, v+B with ∅ ≠ A ⊊ B.
            for &a in &SUBSETS {
                if a != b && a & b == a && corner(a) {
                    chi += 1;
                }
            }
        }
        // Tetrahedra: full chains {x|y|z}-ordered, the six permutations.
        for tet in [[1u8, 3], [1, 5], [2, 3], [2, 6], [4, 5], [4, 6]] {
            if corner(tet[0]) && corner(tet[1]) && corner(7) {
                chi -= 1;
            }
        }
    }
    let components = count_components(grid, &inside);
    Topology { components, genus: components as i64 - chi }
}

/// Connected pieces of `inside` along the split's edges (14 neighbours).
fn count_components(grid: &Grid, inside: &[bool]) -> usize {
    let [nx, ny, nz] = grid.dims.map(|d| d as isize);
    let mut seen = vec![false; inside.len()];
    let mut stack: Vec<usize> = Vec::new();
    let mut count = 0usize;
    for seed in 0..inside.len() {
        if !inside[seed] || seen[seed] {
            continue;
        }
        count += 1;
        seen[seed] = true;
        stack.push(seed);
        while let Some(node) = stack.pop() {
            let [i, j, k] = grid.coords(node).map(|c| c as isize);
            for &s in &SUBSETS {
                let step = [(s & 1) as isize, ((s >> 1) & 1) as isize, ((s >> 2) & 1) as isize];
                for sign in [1isize, -1] {
                    let (a, b, c) = (i + sign * step[0], j + sign * step[1], k + sign * step[2]);
                    if a < 0 || b < 0 || c < 0 || a >= nx || b >= ny || c >= nz {
                        continue;
                    }
                    let n = (a + nx * (b + ny * c)) as usize;
                    if inside[n] && !seen[n] {
                        seen[n] = true;
                        stack.push(n);
                    }
                }
            }
        }
    }
    count
}
