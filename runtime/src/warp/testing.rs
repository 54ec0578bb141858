//! Analytic deformations with exact jets (x, F, ∇F), for the warp's tests and benchmarks (as
//! [`crate::model::testing`] is for models): IPs on a ball lattice deformed by a known map.

use super::deformer::DeformedIp;

/// Position, `F[c][j]` and `∇F[c][j][l]` of a deformation at one rest point.
pub type Jet = ([f64; 3], [[f64; 3]; 3], [[[f64; 3]; 3]; 3]);
/// An analytic deformation: its jet at rest point X.
pub type Map = dyn Fn([f64; 3]) -> Jet;

/// IPs on a regular lattice of spacing h filling the unit ball.
pub fn ball_lattice(h: f64) -> Vec<[f64; 3]> {
    let n = (1.0 / h).ceil() as i32;
    let mut out = Vec::new();
    for i in -n..=n {
        for j in -n..=n {
            for k in -n..=n {
                let p = [i as f64 * h, j as f64 * h, k as f64 * h];
                if p.iter().map(|v| v * v).sum::<f64>() <= 1.0 {
                    out.push(p);
                }
            }
        }
    }
    out
}

/// The deformed IPs at `points` (rest positions) under `map`.
pub fn deformed_ips(points: &[[f64; 3]], map: &Map) -> Vec<DeformedIp> {
    points
        .iter()
        .map(|&p| {
            let (x, f, gf) = map(p);
            DeformedIp::new(x, p, &f, &gf)
        })
        .collect()
}

/// Twist about the y axis by `rate` radians per unit height: smooth, not polynomial.
pub fn twist(rate: f64) -> impl Fn([f64; 3]) -> Jet {
    move |p: [f64; 3]| {
        let [x, y, z] = p;
        let (s, c) = (rate * y).sin_cos();
        let pos = [c * x + s * z, y, -s * x + c * z];
        // ∂/∂y of (c, s) = rate (−s, c).
        let f = [
            [c, rate * (-s * x + c * z), s],
            [0.0, 1.0, 0.0],
            [-s, rate * (-c * x - s * z), c],
        ];
        let r2 = rate * rate;
        let mut g = [[[0.0; 3]; 3]; 3];
        // Row 0: F00 = c, F01 = rate(−s x + c z), F02 = s.
        g[0][0][1] = -rate * s;
        g[0][1][0] = -rate * s;
        g[0][1][1] = r2 * (-c * x - s * z);
        g[0][1][2] = rate * c;
        g[0][2][1] = rate * c;
        // Row 2: F20 = −s, F21 = rate(−c x − s z), F22 = c.
        g[2][0][1] = -rate * c;
        g[2][1][0] = -rate * c;
        g[2][1][1] = r2 * (s * x - c * z);
        g[2][1][2] = -rate * s;
        g[2][2][1] = -rate * s;
        (pos, f, g)
    }
}
