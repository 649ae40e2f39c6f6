//! Markdown tables for docs/turb.md from a TURB or TURB2D record's header:
//! energy and enstrophy during the spin-up and the record, the energy
//! spectrum, the energy balance, the dissipation wavenumber, the statistics
//! and the interpolation error at the exact probes.
//! `cargo run --release -p rlflow-flow --example turb_report -- DATA_DIR [turb|turb2d]`

use std::path::PathBuf;

use rlflow_flow::flow::turb::{self, TurbDatasetConfig, TurbFlow};
use rlflow_flow::flow::turb2d;

fn main() {
    let mut args = std::env::args().skip(1);
    let dir = args.next().map(PathBuf::from).unwrap_or_else(turb::default_data_dir);
    let cfg = match args.next().as_deref() {
        None | Some("turb") => TurbDatasetConfig::default(),
        Some("turb2d") => turb2d::record_config(),
        Some(other) => panic!("unknown record {other:?} (expected turb or turb2d)"),
    };
    let flow = TurbFlow::open(&dir.join(cfg.file_name())).expect("dataset");
    let h = flow.header();
    let s = flow.stats();
    println!("| statistic | value | target |\n|---|---|---|");
    println!("| u_rms | {:.3} | 3.78 ± 5% |", s.u_rms);
    println!("| ω_rms | {:.3} | |", s.omega_rms);
    println!("| τ_ω = 1/ω_rms | {:.4} | 0.11 ± 15% |", s.tau_omega);
    println!("| ω_rms / u_rms | {:.3} | 2.40 |", s.omega_rms / s.u_rms);
    let (e_mean, z_mean) = (0.5 * s.u_rms * s.u_rms, 0.5 * s.omega_rms * s.omega_rms);
    // Per-frame spread: how unsteady the large scales are.
    let sd = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
    };
    println!("| frame-to-frame std of u_rms | {:.3} | |", sd(&h.frame_u_rms));
    // Halves of the record: stationarity.
    let half = h.frames / 2;
    let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
    println!(
        "| u_rms, first / second half | {:.3} / {:.3} | |",
        rms(&h.frame_u_rms[..half]),
        rms(&h.frame_u_rms[half..])
    );
    println!(
        "| interpolation rms rel. error at {} probes: u, ∇u | {:.2e}, {:.2e} | ∇u ≤ 1% |",
        s.probes, s.interp_rel_err_u, s.interp_rel_err_grad
    );
    println!("\nSpin-up (E = ½<|u|²>, Z = ½<ω²>):\n\n| t | E | Z |\n|---|---|---|");
    for d in h.spinup.iter().step_by(5) {
        println!("| {:.1} | {:.3} | {:.2} |", d.time, d.energy, d.enstrophy);
    }
    println!("\nRecord, every 2.5 time units (frame k at t = k·{}):\n\n| t | E | Z |\n|---|---|---|", h.frame_dt);
    for k in (0..h.frames).step_by(250) {
        let (u, w) = (h.frame_u_rms[k], h.frame_omega_rms[k]);
        println!("| {:.1} | {:.3} | {:.2} |", k as f64 * h.frame_dt, 0.5 * u * u, 0.5 * w * w);
    }
    println!("\nmean E = {e_mean:.3}, mean Z = {z_mean:.2}");
    println!("\nTime-averaged energy spectrum (unit shells), with the local slope d ln E / d ln k:\n");
    println!("| k | E(k) | slope |\n|---|---|---|");
    let sp = &h.spectrum;
    for k in [1usize, 2, 3, 4, 5, 6, 8, 10, 12, 16, 20, 24, 32, 40, 48, 56, 64, 72, 80, 85, 96, 112, 128, 144, 160, 170]
    {
        if k + 1 >= sp.len() {
            break;
        }
        let slope = ((sp[k + 1] / sp[k - 1]).ln()) / (((k + 1) as f64) / ((k - 1).max(1) as f64)).ln();
        println!("| {k} | {:.3e} | {:.2} |", sp[k], if k > 1 { slope } else { f64::NAN });
    }
    // Energy balance at stationarity: the forcing injects ε; the linear drag
    // removes 2αE and the hyperviscosity Σ 2ν k^(2p) E(k).
    let dns = &h.dns;
    let drag = 2.0 * dns.drag * e_mean;
    let hyper = |k: usize| 2.0 * dns.hyperviscosity * (k as f64).powi(2 * dns.hyper_order as i32) * sp[k];
    let hyper_total: f64 = (1..sp.len()).map(hyper).sum();
    // The record's mean E is uncertain: the large scales are intermittent.
    // Its standard error from the means of 5-time-unit blocks (about four
    // drag times each, so nearly independent).
    let block = ((5.0 / h.frame_dt).round() as usize).max(1);
    let block_e: Vec<f64> = h
        .frame_u_rms
        .chunks_exact(block)
        .map(|c| c.iter().map(|u| 0.5 * u * u).sum::<f64>() / c.len() as f64)
        .collect();
    let se = if block_e.len() > 1 {
        sd(&block_e) * (block_e.len() as f64 / (block_e.len() - 1) as f64).sqrt() / (block_e.len() as f64).sqrt()
    } else {
        f64::NAN
    };
    println!(
        "\nenergy balance: injection {:.3}, drag 2αE {:.3} ± {:.3} (standard error of {} blocks of 5 time units), hyperviscosity {:.3e}, (drag + hyper)/injection {:.4} ± {:.4}",
        dns.energy_injection,
        drag,
        2.0 * dns.drag * se,
        block_e.len(),
        hyper_total,
        (drag + hyper_total) / dns.energy_injection,
        2.0 * dns.drag * se / dns.energy_injection
    );
    // Enstrophy leaves by the drag (2αZ) and, at the end of the cascade, by
    // the hyperviscosity: the second's share measures the cascade.
    let hyper_z: f64 = (1..sp.len()).map(|k| (k * k) as f64 * hyper(k)).sum();
    let drag_z = 2.0 * dns.drag * z_mean;
    println!(
        "enstrophy dissipation: drag 2αZ {drag_z:.2}, hyperviscosity {hyper_z:.2} ({:.0} % of the total)",
        100.0 * hyper_z / (hyper_z + drag_z)
    );
    // The enstrophy dissipation spectrum k² · 2ν k^(2p) E(k) peaks at the
    // dissipation wavenumber k_d; (k_d / k_f)² measures the Reynolds number
    // of the enstrophy cascade.
    let k_d =
        (1..sp.len()).max_by(|&a, &b| ((a * a) as f64 * hyper(a)).total_cmp(&((b * b) as f64 * hyper(b)))).unwrap();
    let k_f = 0.5 * (dns.forcing_k_min + dns.forcing_k_max);
    println!("dissipation wavenumber k_d = {k_d} (peak of k² · 2ν k^(2p) E(k)), k_d / k_f = {:.1}", k_d as f64 / k_f);
    println!("\nsolver steps {}, {} frames of {}², sha256 {}", h.solver_steps, h.frames, h.grid, flow.sha256());
}
