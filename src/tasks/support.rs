//! Planar geometry for the support polygon: the convex hull of the support points projected on the
//! floor, shrunk by a margin, and the nearest point inside it.
//!
//! Hand-written because it is a few dozen lines on at most a handful of points and must not allocate
//! in the solver loop (the caller passes scratch vectors); a geometry crate would bring far more.

/// 2-D cross product of (b - a) and (c - a).
fn cross(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// Convex hull (counter-clockwise, no repeated point) of `points` into `hull`, by the monotone chain
/// method. `points` is sorted in place.
pub fn convex_hull(points: &mut [[f64; 2]], hull: &mut Vec<[f64; 2]>) {
    hull.clear();
    points.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    if points.len() < 3 {
        hull.extend_from_slice(points);
        if hull.len() == 2 && hull[0] == hull[1] {
            hull.pop();
        }
        return;
    }
    for &p in points.iter() {
        while hull.len() >= 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(p);
    }
    let lower = hull.len() + 1;
    for &p in points.iter().rev().skip(1) {
        while hull.len() >= lower && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(p);
    }
    hull.pop();
}

/// Moves every edge of a counter-clockwise convex polygon inward by `margin` (metres) and writes the
/// new vertices into `out`. When the margin is larger than the polygon allows, the result collapses
/// to the centroid.
pub fn shrink_polygon(hull: &[[f64; 2]], margin: f64, out: &mut Vec<[f64; 2]>) {
    out.clear();
    let n = hull.len();
    if n < 3 || margin <= 0.0 {
        out.extend_from_slice(hull);
        return;
    }
    // Offset line k: points x with normal_k . x = c_k, normal pointing inward (left of the edge).
    let line = |k: usize| {
        let a = hull[k];
        let b = hull[(k + 1) % n];
        let d = [b[0] - a[0], b[1] - a[1]];
        let len = (d[0] * d[0] + d[1] * d[1]).sqrt().max(1e-12);
        let normal = [-d[1] / len, d[0] / len];
        (normal, normal[0] * a[0] + normal[1] * a[1] + margin)
    };
    for k in 0..n {
        let (n1, c1) = line((k + n - 1) % n);
        let (n2, c2) = line(k);
        let det = n1[0] * n2[1] - n1[1] * n2[0];
        if det.abs() < 1e-12 {
            continue;
        }
        out.push([(c1 * n2[1] - c2 * n1[1]) / det, (n1[0] * c2 - n2[0] * c1) / det]);
    }
    // The offset polygon is valid only if every vertex is inside every offset half-plane.
    let valid = out.len() == n
        && out.iter().all(|p| {
            (0..n).all(|k| {
                let (nk, ck) = line(k);
                nk[0] * p[0] + nk[1] * p[1] >= ck - 1e-9
            })
        });
    if !valid {
        let mut c = [0.0, 0.0];
        for p in hull {
            c[0] += p[0] / n as f64;
            c[1] += p[1] / n as f64;
        }
        out.clear();
        out.push(c);
    }
}

/// The point of the convex polygon (counter-clockwise; 1 or 2 points are a point or a segment)
/// nearest to `p`; `p` itself when inside.
pub fn nearest_inside(polygon: &[[f64; 2]], p: [f64; 2]) -> [f64; 2] {
    match polygon.len() {
        0 => p,
        1 => polygon[0],
        2 => closest_on_segment(polygon[0], polygon[1], p),
        n => {
            let inside = (0..n).all(|k| cross(polygon[k], polygon[(k + 1) % n], p) >= 0.0);
            if inside {
                return p;
            }
            let mut best = polygon[0];
            let mut best_d = f64::INFINITY;
            for k in 0..n {
                let c = closest_on_segment(polygon[k], polygon[(k + 1) % n], p);
                let d = (c[0] - p[0]).powi(2) + (c[1] - p[1]).powi(2);
                if d < best_d {
                    best_d = d;
                    best = c;
                }
            }
            best
        }
    }
}

/// For `p` inside the convex polygon (counter-clockwise, at least 3 vertices): its distance to the
/// nearest edge line and that edge's outward unit normal. For a point inside a convex polygon the
/// nearest edge line is the nearest edge, so this is the distance to the boundary. `None` when `p` is
/// outside or the polygon has no interior.
pub fn depth_inside(polygon: &[[f64; 2]], p: [f64; 2]) -> Option<(f64, [f64; 2])> {
    let n = polygon.len();
    if n < 3 {
        return None;
    }
    let mut best: Option<(f64, [f64; 2])> = None;
    for k in 0..n {
        let a = polygon[k];
        let b = polygon[(k + 1) % n];
        let d = [b[0] - a[0], b[1] - a[1]];
        let len = (d[0] * d[0] + d[1] * d[1]).sqrt();
        if len < 1e-12 {
            continue;
        }
        // Left of a counter-clockwise edge is inside.
        let depth = (d[0] * (p[1] - a[1]) - d[1] * (p[0] - a[0])) / len;
        if depth < 0.0 {
            return None;
        }
        if best.is_none_or(|(b, _)| depth < b) {
            best = Some((depth, [d[1] / len, -d[0] / len]));
        }
    }
    best
}

fn closest_on_segment(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> [f64; 2] {
    let d = [b[0] - a[0], b[1] - a[1]];
    let len2 = d[0] * d[0] + d[1] * d[1];
    if len2 < 1e-24 {
        return a;
    }
    let t = (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / len2).clamp(0.0, 1.0);
    [a[0] + t * d[0], a[1] + t * d[1]]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_inside_a_square() {
        let square = vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let (depth, outward) = depth_inside(&square, [0.9, 0.4]).unwrap();
        assert!((depth - 0.1).abs() < 1e-12);
        assert!((outward[0] - 1.0).abs() < 1e-12 && outward[1].abs() < 1e-12, "{outward:?}");
        let (depth, outward) = depth_inside(&square, [0.5, 0.02]).unwrap();
        assert!((depth - 0.02).abs() < 1e-12);
        assert!(outward[0].abs() < 1e-12 && (outward[1] + 1.0).abs() < 1e-12, "{outward:?}");
        assert!(depth_inside(&square, [1.2, 0.5]).is_none());
        assert!(depth_inside(&square[..2], [0.5, 0.0]).is_none());
    }

    #[test]
    fn hull_of_square_with_inner_point() {
        let mut pts = vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]];
        let mut hull = Vec::new();
        convex_hull(&mut pts, &mut hull);
        assert_eq!(hull.len(), 4);
        assert!(!hull.contains(&[0.5, 0.5]));
    }

    #[test]
    fn shrink_and_nearest() {
        let hull = vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let mut shrunk = Vec::new();
        shrink_polygon(&hull, 0.1, &mut shrunk);
        assert_eq!(shrunk.len(), 4);
        for p in &shrunk {
            assert!(p[0] > 0.0999 && p[0] < 0.9001 && p[1] > 0.0999 && p[1] < 0.9001);
        }
        let inside = nearest_inside(&shrunk, [0.5, 0.5]);
        assert_eq!(inside, [0.5, 0.5]);
        let out = nearest_inside(&shrunk, [2.0, 0.5]);
        assert!((out[0] - 0.9).abs() < 1e-12 && (out[1] - 0.5).abs() < 1e-12);
        // Too large a margin collapses to the centroid.
        shrink_polygon(&hull, 0.7, &mut shrunk);
        assert_eq!(shrunk.len(), 1);
        assert!((shrunk[0][0] - 0.5).abs() < 1e-12);
    }
}
