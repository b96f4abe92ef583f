//! Exact k-nearest-neighbour search over the prior's database, in the few principal directions the
//! model searches in ([`super::model::SEARCH_DIMS`]).
//!
//! Why not a general k-d tree (`kiddo` was used first): the prior's queries are often far from
//! every database frame (a motion unlike the corpus), and there a k-d tree visits most of its
//! leaves, with a branch and a heap operation per point. This index is built for the prior's two
//! facts instead:
//!
//! - **The database is motion**, stored frame after frame, so eight consecutive frames lie close
//!   together in feature space. The points are kept in that order in blocks of [`LANES`], each
//!   block dimension by dimension, so that one block's eight distances are computed side by side
//!   in vector registers. Above the blocks sit two levels of axis-aligned bounding boxes (eight
//!   blocks under a box, eight boxes under a group), stored the same way, and a box whose nearest
//!   point is farther than the current k-th neighbour is skipped whole.
//! - **Consecutive queries are close** (a session queries once per frame), so a query starts from
//!   the blocks that held the previous query's neighbours: that gives a tight bound before the
//!   scan, and the scan then skips nearly every box.
//!
//! The answer does not depend on the warm start or the order of the scan: a block or box is
//! skipped only when its bound, computed with the same rounding as the distances, is no nearer
//! than the k-th neighbour found. Only among points at exactly the k-th distance does the order
//! decide: the one found first is kept.
//!
//! ```
//! use primo::prior::search::{Index, Query};
//! let points: Vec<[f32; 2]> = (0..100).map(|i| [i as f32, 0.0]).collect();
//! let index = Index::new(&points);
//! let mut query = Query::default();
//! let found = index.nearest(&[41.2, 0.0], 3, &mut query);
//! let items: Vec<u32> = found.iter().map(|&(_, i)| i).collect();
//! assert_eq!(items, [41, 42, 40]);
//! ```

/// Points, boxes or groups handled together, in vector registers.
pub const LANES: usize = 8;

type Lanes = [f32; LANES];

/// Eight axis-aligned boxes, dimension by dimension. An unused slot has `lo = +inf` and
/// `hi = -inf`, so its bound is infinite and it is never entered.
#[derive(Clone)]
struct Boxes<const D: usize> {
    lo: [Lanes; D],
    hi: [Lanes; D],
}

impl<const D: usize> Boxes<D> {
    fn empty() -> Self {
        Boxes { lo: [[f32::INFINITY; LANES]; D], hi: [[f32::NEG_INFINITY; LANES]; D] }
    }

    /// Squared distance from `z` to each box (0 inside), never more than the squared distance
    /// [`block_distances`] computes to any point inside: each term is the clamped form of the same
    /// difference, and rounding is monotonic.
    #[inline(always)]
    fn bounds(&self, z: &[f32; D]) -> Lanes {
        let mut d2 = [0f32; LANES];
        for ((lo, hi), &zd) in self.lo.iter().zip(&self.hi).zip(z) {
            for ((acc, &l), &h) in d2.iter_mut().zip(lo).zip(hi) {
                let e = (l - zd).max(zd - h).max(0.0);
                *acc += e * e;
            }
        }
        d2
    }

    fn include(&mut self, slot: usize, lo: &[f32; D], hi: &[f32; D]) {
        for d in 0..D {
            self.lo[d][slot] = self.lo[d][slot].min(lo[d]);
            self.hi[d][slot] = self.hi[d][slot].max(hi[d]);
        }
    }
}

/// Squared distances from `z` to the block's eight points. Padding points lie at infinity.
#[inline(always)]
fn block_distances<const D: usize>(block: &[Lanes; D], z: &[f32; D]) -> Lanes {
    let mut d2 = [0f32; LANES];
    for (dim, &zd) in block.iter().zip(z) {
        for (acc, &p) in d2.iter_mut().zip(dim) {
            let e = p - zd;
            *acc += e * e;
        }
    }
    d2
}

/// The search index: the points in blocks, with two levels of boxes above them.
pub struct Index<const D: usize> {
    blocks: Vec<[Lanes; D]>,
    /// `boxes[g]` bounds blocks `8 g .. 8 g + 8`.
    boxes: Vec<Boxes<D>>,
    /// `groups[h]` bounds the blocks under `boxes[8 h .. 8 h + 8]`.
    groups: Vec<Boxes<D>>,
    len: usize,
}

/// What one caller keeps between queries: the answer, and the blocks to start the next query
/// from. One per session, so that no query allocates once it is warm.
#[derive(Default)]
pub struct Query {
    found: Vec<(f32, u32)>,
    warm_blocks: Vec<u32>,
}

impl<const D: usize> Index<D> {
    /// Indexes `points` in their order (the database's frame order, which keeps blocks compact).
    /// Points with a non-finite coordinate are never returned.
    pub fn new(points: &[[f32; D]]) -> Index<D> {
        let block_count = points.len().div_ceil(LANES);
        let mut blocks = vec![[[f32::INFINITY; LANES]; D]; block_count];
        let mut boxes = vec![Boxes::empty(); block_count.div_ceil(LANES)];
        let mut groups = vec![Boxes::empty(); boxes.len().div_ceil(LANES)];
        for (i, p) in points.iter().enumerate() {
            if p.iter().any(|v| !v.is_finite()) {
                continue;
            }
            let b = i / LANES;
            for (dim, &v) in blocks[b].iter_mut().zip(p) {
                dim[i % LANES] = v;
            }
            boxes[b / LANES].include(b % LANES, p, p);
        }
        for (g, slot) in boxes.iter().enumerate() {
            for s in 0..LANES {
                let lo: [f32; D] = std::array::from_fn(|d| slot.lo[d][s]);
                let hi: [f32; D] = std::array::from_fn(|d| slot.hi[d][s]);
                groups[g / LANES].include(g % LANES, &lo, &hi);
            }
        }
        Index { blocks, boxes, groups, len: points.len() }
    }

    /// Number of points indexed.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The `k` points nearest to `z`, as (squared distance, index), nearest first. Fewer when the
    /// index holds fewer finite points.
    pub fn nearest<'q>(&self, z: &[f32; D], k: usize, query: &'q mut Query) -> &'q [(f32, u32)] {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            unsafe { self.nearest_avx2(z, k, query) };
            return &query.found;
        }
        self.nearest_portable(z, k, query);
        &query.found
    }

    /// The same code compiled for 256-bit vectors (the default target has only 128-bit ones); the
    /// arithmetic is the same, so the answer is too.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn nearest_avx2(&self, z: &[f32; D], k: usize, query: &mut Query) {
        self.nearest_portable(z, k, query)
    }

    #[inline(always)]
    fn nearest_portable(&self, z: &[f32; D], k: usize, query: &mut Query) {
        let Query { found, warm_blocks } = query;
        found.clear();
        if k == 0 {
            warm_blocks.clear();
            return;
        }
        let mut worst = f32::INFINITY;
        warm_blocks.sort_unstable();
        warm_blocks.dedup();
        warm_blocks.retain(|&b| (b as usize) < self.blocks.len());
        for &b in warm_blocks.iter() {
            self.scan_block(b as usize, z, k, found, &mut worst);
        }
        for (h, group) in self.groups.iter().enumerate() {
            let group_bounds = group.bounds(z);
            for (slot, &bound) in group_bounds.iter().enumerate() {
                if bound >= worst {
                    continue;
                }
                let g = h * LANES + slot;
                let box_bounds = self.boxes[g].bounds(z);
                for (lane, &bound) in box_bounds.iter().enumerate() {
                    let b = g * LANES + lane;
                    if bound < worst && warm_blocks.binary_search(&(b as u32)).is_err() {
                        self.scan_block(b, z, k, found, &mut worst);
                    }
                }
            }
        }
        warm_blocks.clear();
        warm_blocks.extend(found.iter().map(|&(_, i)| i / LANES as u32));
    }

    #[inline(always)]
    fn scan_block(&self, b: usize, z: &[f32; D], k: usize, found: &mut Vec<(f32, u32)>, worst: &mut f32) {
        let d2 = block_distances(&self.blocks[b], z);
        for (lane, &v) in d2.iter().enumerate() {
            if v < *worst {
                let at = found.partition_point(|&(w, _)| w <= v);
                if found.len() == k {
                    found.pop();
                }
                found.insert(at, (v, (b * LANES + lane) as u32));
                if found.len() == k {
                    *worst = found[k - 1].0;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every point's squared distance, sorted, as the definition of the answer.
    fn brute_force<const D: usize>(points: &[[f32; D]], z: &[f32; D], k: usize) -> Vec<(f32, u32)> {
        let mut all: Vec<(f32, u32)> = points
            .iter()
            .enumerate()
            .filter(|(_, p)| p.iter().all(|v| v.is_finite()))
            .map(|(i, p)| {
                let mut s = 0f32;
                for d in 0..D {
                    let e = p[d] - z[d];
                    s += e * e;
                }
                (s, i as u32)
            })
            .collect();
        all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        all.truncate(k);
        all
    }

    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f32 {
            self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (self.0 >> 40) as f32 / (1u64 << 24) as f32 - 0.5
        }
    }

    /// A random walk (like a motion's features, consecutive points close) plus isolated points,
    /// queried near and far, cold and warm, against the exhaustive answer: the distances must be
    /// equal, and the items too where no two distances tie.
    #[test]
    fn equals_the_exhaustive_search() {
        let mut rng = Lcg(7);
        for &len in &[1usize, 7, 8, 9, 63, 64, 65, 513, 3001] {
            let mut walk = [0f32; 5];
            let points: Vec<[f32; 5]> = (0..len)
                .map(|i| {
                    if i % 97 == 13 {
                        return std::array::from_fn(|_| 4.0 * rng.next());
                    }
                    for (d, w) in walk.iter_mut().enumerate() {
                        *w = 0.97 * *w + 0.2 * rng.next() / (1.0 + d as f32);
                    }
                    walk
                })
                .collect();
            let index = Index::new(&points);
            let mut query = Query::default();
            for q in 0..60 {
                let spread = if q % 3 == 0 { 5.0 } else { 0.5 };
                let z: [f32; 5] = std::array::from_fn(|_| spread * rng.next());
                for &k in &[1usize, 4, 16, 40] {
                    let expected = brute_force(&points, &z, k);
                    let found = index.nearest(&z, k, &mut query).to_vec();
                    assert_eq!(found.len(), expected.len(), "len {len}, k {k}");
                    for (f, e) in found.iter().zip(&expected) {
                        assert_eq!(f.0, e.0, "len {len}, k {k}, query {q}");
                    }
                    let mut items: Vec<u32> = found.iter().map(|f| f.1).collect();
                    let mut want: Vec<u32> = expected.iter().map(|e| e.1).collect();
                    items.sort_unstable();
                    want.sort_unstable();
                    assert_eq!(items, want, "len {len}, k {k}, query {q}");
                }
            }
        }
    }

    #[test]
    fn non_finite_points_are_never_returned_and_k_zero_finds_nothing() {
        let points = [[0.0f32, 0.0], [f32::NAN, 0.0], [1.0, f32::INFINITY], [2.0, 0.0]];
        let index = Index::new(&points);
        let mut query = Query::default();
        let items: Vec<u32> = index.nearest(&[0.9, 0.0], 10, &mut query).iter().map(|f| f.1).collect();
        assert_eq!(items, [0, 3]);
        assert!(index.nearest(&[0.9, 0.0], 0, &mut query).is_empty());
        assert!(Index::<2>::new(&[]).nearest(&[0.0, 0.0], 3, &mut query).is_empty());
    }
}
