//! How to store and interpolate TURB: interpolation error of candidate
//! schemes against exact spectral values, on a freshly spun-up 256² flow.
//! `cargo run --release -p rlflow-dns --example interp_study -- [spin]`

use rand::Rng as _;
use rlflow_dns::dns::{Dns, DnsConfig};
use rlflow_num::rng;

/// Coefficients (ascending powers of s) of the Lagrange basis polynomials of
/// the nodes first, first + 1, …
fn basis(s_nodes: usize) -> Vec<Vec<f64>> {
    let first = -(s_nodes as f64 / 2.0 - 1.0);
    (0..s_nodes)
        .map(|m| {
            let xm = first + m as f64;
            let mut c = vec![1.0];
            for j in 0..s_nodes {
                if j == m {
                    continue;
                }
                let xj = first + j as f64;
                let mut next = vec![0.0; c.len() + 1];
                for (p, &a) in c.iter().enumerate() {
                    next[p + 1] += a / (xm - xj);
                    next[p] -= a * xj / (xm - xj);
                }
                c = next;
            }
            c
        })
        .collect()
}

/// Weights for derivative order d at s (in grid units).
fn weights(b: &[Vec<f64>], s: f64, d: usize) -> Vec<f64> {
    b.iter()
        .map(|c| {
            let mut v = 0.0;
            for (p, &a) in c.iter().enumerate().skip(d) {
                let mut f = 1.0;
                for q in 0..d {
                    f *= (p - q) as f64;
                }
                v += a * f * s.powi((p - d) as i32);
            }
            v
        })
        .collect()
}

/// Interpolate derivative (dx, dz) of field `f` (n×n, [z][x]) at (x, z) with stencil S.
fn interp(f: &[f64], n: usize, b: &[Vec<f64>], x: f64, z: f64, dx: usize, dz: usize) -> f64 {
    let s_nodes = b.len();
    let h = std::f64::consts::TAU / n as f64;
    let (gx, gz) = (x / h, z / h);
    let (ix, iz) = (gx.floor(), gz.floor());
    let (wx, wz) = (weights(b, gx - ix, dx), weights(b, gz - iz, dz));
    let first = -(s_nodes as isize / 2 - 1);
    let mut acc = 0.0;
    for a in 0..s_nodes {
        let row = (iz as isize + first + a as isize).rem_euclid(n as isize) as usize;
        for c in 0..s_nodes {
            let col = (ix as isize + first + c as isize).rem_euclid(n as isize) as usize;
            acc += wz[a] * wx[c] * f[row * n + col];
        }
    }
    acc / h.powi((dx + dz) as i32)
}

fn main() {
    let spin: f64 = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(3.0);
    let mut dns = Dns::new(DnsConfig::default());
    dns.advance_to(spin);
    let d = dns.diagnostics();
    eprintln!("t={} u_rms={:.3} w_rms={:.3}", d.time, d.u_rms, d.omega_rms);
    let n = 256;
    let fields = dns.fields();
    // ψ on the grid: from u_z = −∂xψ is awkward; rebuild ψ̂ = ω̂/k² by a dedicated pass.
    let psi = {
        let spec = dns.vorticity_spectrum();
        let mut out = vec![0.0; n * n];
        // Direct inverse DFT would be slow; use the evaluate-free route: ψ(x) = Σ ψ̂ e^{ikx}
        // through separable sums (n² · n), fine for a study.
        let kk = |m: usize| if m <= n / 2 { m as f64 } else { m as f64 - n as f64 };
        let h = std::f64::consts::TAU / n as f64;
        // Row transform along kz for each kx: g[kx][j] = Σ_kz ψ̂ e^{i kz z_j}.
        let mut g = vec![rustfft::num_complex::Complex::<f64>::default(); n * n];
        for a in 0..n {
            for b in 0..n {
                let k2 = kk(a) * kk(a) + kk(b) * kk(b);
                if k2 == 0.0 || spec[a * n + b].norm() == 0.0 {
                    continue;
                }
                let p = spec[a * n + b] / k2;
                for j in 0..n {
                    g[a * n + j] += p * rustfft::num_complex::Complex::from_polar(1.0, kk(b) * j as f64 * h);
                }
            }
        }
        for j in 0..n {
            for i in 0..n {
                let mut v = 0.0;
                for a in 0..n {
                    v += (g[a * n + j] * rustfft::num_complex::Complex::from_polar(1.0, kk(a) * i as f64 * h)).re;
                }
                out[j * n + i] = v;
            }
        }
        out
    };
    let sub = |f: &Vec<f64>| -> Vec<f64> {
        let m = n / 2;
        let mut o = vec![0.0; m * m];
        for j in 0..m {
            for i in 0..m {
                o[j * m + i] = f[2 * j * n + 2 * i];
            }
        }
        o
    };
    let f128: Vec<Vec<f64>> = fields.iter().map(sub).collect();
    let mut rng = rng::stream(5, 0);
    let pts: Vec<(f64, f64)> = (0..400)
        .map(|_| (rng.random::<f64>() * std::f64::consts::TAU, rng.random::<f64>() * std::f64::consts::TAU))
        .collect();
    let truth: Vec<[f64; 5]> = pts.iter().map(|&(x, z)| dns.evaluate(x, z)).collect();
    let report = |name: &str, get: &dyn Fn(f64, f64) -> [f64; 5]| {
        let (mut eu, mut nu, mut eg, mut ng) = (0.0, 0.0, 0.0, 0.0);
        for (p, t) in pts.iter().zip(&truth) {
            let v = get(p.0, p.1);
            for c in 0..5 {
                let e = (v[c] - t[c]).powi(2);
                if c < 2 {
                    eu += e;
                    nu += t[c] * t[c];
                } else {
                    eg += e;
                    ng += t[c] * t[c];
                }
            }
        }
        println!("{name:40} u {:.2e}  grad {:.2e}", (eu / nu).sqrt(), (eg / ng).sqrt());
    };
    for s in [4, 6, 8] {
        let b = basis(s);
        report(&format!("5 fields @128, stencil {s}"), &|x, z| {
            std::array::from_fn(|c| interp(&f128[c], n / 2, &b, x, z, 0, 0))
        });
        report(&format!("5 fields @256, stencil {s}"), &|x, z| {
            std::array::from_fn(|c| interp(&fields[c], n, &b, x, z, 0, 0))
        });
        report(&format!("psi @256, stencil {s}"), &|x, z| {
            let dz = interp(&psi, n, &b, x, z, 0, 1);
            let dxp = interp(&psi, n, &b, x, z, 1, 0);
            let dxz = interp(&psi, n, &b, x, z, 1, 1);
            let dxx = interp(&psi, n, &b, x, z, 2, 0);
            let dzz = interp(&psi, n, &b, x, z, 0, 2);
            [dz, -dxp, dxz, -dxx, dzz]
        });
        report(&format!("u @128 + grad @256, stencil {s}"), &|x, z| {
            std::array::from_fn(|c| {
                if c < 2 {
                    interp(&f128[c], n / 2, &b, x, z, 0, 0)
                } else {
                    interp(&fields[c], n, &b, x, z, 0, 0)
                }
            })
        });
    }
    // Time: linear interpolation between exact values 0.01 apart, at the midpoint.
    let t0: Vec<[f64; 5]> = truth.clone();
    dns.advance_to(spin + 0.005);
    let mid: Vec<[f64; 5]> = pts.iter().map(|&(x, z)| dns.evaluate(x, z)).collect();
    dns.advance_to(spin + 0.01);
    let t1: Vec<[f64; 5]> = pts.iter().map(|&(x, z)| dns.evaluate(x, z)).collect();
    let (mut eu, mut nu, mut eg, mut ng) = (0.0, 0.0, 0.0, 0.0);
    for k in 0..pts.len() {
        for c in 0..5 {
            let lin = 0.5 * (t0[k][c] + t1[k][c]);
            let e = (lin - mid[k][c]).powi(2);
            if c < 2 {
                eu += e;
                nu += mid[k][c].powi(2);
            } else {
                eg += e;
                ng += mid[k][c].powi(2);
            }
        }
    }
    println!(
        "{:40} u {:.2e}  grad {:.2e}",
        "linear in time, midpoint (exact space)",
        (eu / nu).sqrt(),
        (eg / ng).sqrt()
    );
}
