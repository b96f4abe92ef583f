//! Criterion benchmarks of the prior's nearest-neighbour search (`cargo bench --bench
//! prior_search`): [`primo::prior::search::Index`] against the exhaustive scan it must equal, on a
//! database shaped like the corpus (20 000 frames of a smooth random walk in 10 dimensions, the
//! variance falling with the dimension as principal components' does), k = 16. Queries follow a
//! walk of their own, as a session's do frame after frame: `near` stays beside the database,
//! `far` is shifted away from it along the first direction (motion unlike the corpus).

use criterion::{criterion_group, criterion_main, Criterion};
use primo::prior::search::{Index, Query};
use std::hint::black_box;

const DIMS: usize = 10;

struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> f32 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (self.0 >> 40) as f32 / (1u64 << 24) as f32 - 0.5
    }
}

fn walk(rng: &mut Lcg, len: usize, offset: f32) -> Vec<[f32; DIMS]> {
    let mut at = [0f32; DIMS];
    (0..len)
        .map(|_| {
            for (d, a) in at.iter_mut().enumerate() {
                *a = 0.995 * *a + 0.05 * rng.next() / (1.0 + d as f32);
            }
            std::array::from_fn(|d| at[d] + if d == 0 { offset } else { 0.0 })
        })
        .collect()
}

fn exhaustive(points: &[[f32; DIMS]], z: &[f32; DIMS], k: usize, found: &mut Vec<(f32, u32)>) {
    found.clear();
    for (i, p) in points.iter().enumerate() {
        let d2: f32 = p.iter().zip(z).map(|(a, b)| (a - b) * (a - b)).sum();
        if found.len() < k || d2 < found[k - 1].0 {
            let at = found.partition_point(|&(w, _)| w <= d2);
            found.insert(at, (d2, i as u32));
            found.truncate(k);
        }
    }
}

fn search(c: &mut Criterion) {
    let mut rng = Lcg(11);
    let points = walk(&mut rng, 20_000, 0.0);
    let index = Index::new(&points);
    for (name, offset) in [("near", 0.0f32), ("far", 0.5)] {
        let queries = walk(&mut rng, 1000, offset);
        let mut query = Query::default();
        let mut i = 0;
        c.bench_function(&format!("prior_search/index/{name}"), |b| {
            b.iter(|| {
                i = (i + 1) % queries.len();
                black_box(index.nearest(&queries[i], 16, &mut query).len())
            })
        });
        let mut found = Vec::with_capacity(17);
        c.bench_function(&format!("prior_search/exhaustive/{name}"), |b| {
            b.iter(|| {
                i = (i + 1) % queries.len();
                exhaustive(&points, &queries[i], 16, &mut found);
                black_box(found.len())
            })
        });
    }
}

criterion_group!(benches, search);
criterion_main!(benches);
