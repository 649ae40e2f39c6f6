//! Tuning runs of the TURB DNS: spin up, then average u_rms, ω_rms and the
//! energy spectrum. `cargo run --release -p rlflow-dns --example dns_tune -- KEY=VALUE…`
//! with keys of `DnsConfig` plus `spin` and `avg` (time units).

use std::time::Instant;

use rlflow_dns::dns::{Dns, DnsConfig};

fn main() {
    let mut cfg = DnsConfig::default();
    let (mut spin, mut avg) = (10.0, 10.0);
    for arg in std::env::args().skip(1) {
        let (k, v) = arg.split_once('=').expect("KEY=VALUE");
        let x: f64 = v.parse().expect("number");
        match k {
            "n" => cfg.n = x as usize,
            "nu" => cfg.hyperviscosity = x,
            "p" => cfg.hyper_order = x as u32,
            "drag" => cfg.drag = x,
            "kmin" => cfg.forcing_k_min = x,
            "kmax" => cfg.forcing_k_max = x,
            "eps" => cfg.energy_injection = x,
            "tauf" => cfg.forcing_time = x,
            "cfl" => cfg.cfl = x,
            "seed" => cfg.seed = x as u64,
            "spin" => spin = x,
            "avg" => avg = x,
            _ => panic!("unknown key {k}"),
        }
    }
    eprintln!("{cfg:?}");
    let started = Instant::now();
    let mut dns = Dns::new(cfg);
    let mut steps = 0;
    let mut t = 0.0;
    while t < spin - 1e-9 {
        t += 0.5;
        steps += dns.advance_to(t);
        let d = dns.diagnostics();
        eprintln!(
            "spin t={:5.1} E={:8.3} Z={:9.2} u_rms={:.3} w_rms={:.3}",
            d.time, d.energy, d.enstrophy, d.u_rms, d.omega_rms
        );
    }
    let (mut u2, mut w2, mut count) = (0.0, 0.0, 0.0);
    let mut spec = vec![0.0; dns.energy_spectrum().len()];
    let t_spin = t;
    while t < spin + avg - 1e-9 {
        t += 0.05;
        steps += dns.advance_to(t);
        let d = dns.diagnostics();
        u2 += d.u_rms * d.u_rms;
        w2 += d.omega_rms * d.omega_rms;
        count += 1.0;
        for (s, e) in spec.iter_mut().zip(dns.energy_spectrum()) {
            *s += e;
        }
        if ((t - t_spin) / 1.0).fract().abs() < 1e-6 || ((t - t_spin) / 1.0).fract() > 1.0 - 1e-6 {
            eprintln!("avg  t={:5.1} u_rms={:.3} w_rms={:.3}", d.time, d.u_rms, d.omega_rms);
        }
    }
    let (u_rms, w_rms) = ((u2 / count).sqrt(), (w2 / count).sqrt());
    let wall = started.elapsed().as_secs_f64();
    println!(
        "u_rms={u_rms:.3} omega_rms={w_rms:.3} tau_omega={:.4} steps={steps} wall={wall:.1}s per_step={:.2}ms",
        1.0 / w_rms,
        1e3 * wall / steps as f64
    );
    for (k, s) in spec.iter().enumerate().take(40) {
        println!("k={k:3} E={:.4e}", s / count);
    }
}
