//! A forced 3D homogeneous isotropic turbulence run of `rlflow_dns::dns3d`:
//! spin up to stationarity, average over a stationary window, print a JSON
//! summary (energy balance, one-point statistics, compensated spectrum, a
//! Kolmogorov-constant estimate, cost) on stdout; progress goes to stderr
//! once per large-eddy time.
//!
//! `cargo run --release -p rlflow-dns --example hit3d -- --n 64 [--eps 0.1]
//! [--kmax-eta 1] [--nu ν] [--kf 2.5] [--cfl 0.8] [--seed 0] [--e0 0.5]
//! [--k0 3] [--spin 10] [--avg 20] [--samples 10] [--ck-range 3,6]`.
//! `--spin` and `--avg` count large-eddy times `T_L`; `--samples` is the
//! number of spectrum samples per `T_L`; `--ck-range lo,hi` the shells over
//! which the compensated shell-averaged spectrum `ε^{-2/3} k^{5/3} E(k)` is
//! averaged into the Kolmogorov-constant estimate (default: the first shells
//! above the forcing band `k_f = 2.5` with `k η ≲ 0.3`; at 64³ that is the
//! bottleneck, not an inertial range, see docs/turb3d.md).

use std::time::Instant;

use rlflow_dns::dns3d::{dealias_kmax, Dns3d, Dns3dConfig};

fn parse<T: std::str::FromStr>(key: &str, v: Option<String>) -> T {
    let v = v.unwrap_or_else(|| panic!("{key} needs a value"));
    v.parse().unwrap_or_else(|_| panic!("bad value {v} for {key}"))
}

/// CPU seconds of this process (user + system), from /proc/self/stat.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the ")" of the command name; utime and stime are fields 14 and 15.
    let rest = stat.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
    let f: Vec<f64> = rest.split_whitespace().map(|x| x.parse().unwrap_or(0.0)).collect();
    if f.len() > 13 {
        (f[11] + f[12]) / 100.0 // clock ticks (USER_HZ = 100 on Linux)
    } else {
        f64::NAN
    }
}

/// Peak resident memory of this process in bytes (VmHWM).
fn peak_rss() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

fn main() {
    let (mut n, mut eps, mut kmax_eta) = (64usize, 0.1f64, 1.0f64);
    let (mut nu, mut kf, mut cfl, mut seed, mut e0, mut k0) = (None, 2.5, 0.8, 0u64, 0.5, 3.0);
    let (mut spin, mut avg, mut samples) = (10.0f64, 20.0f64, 10usize);
    let mut ck_range = (3usize, 6usize);
    let mut args = std::env::args().skip(1);
    while let Some(key) = args.next() {
        match key.as_str() {
            "--n" => n = parse(&key, args.next()),
            "--eps" => eps = parse(&key, args.next()),
            "--kmax-eta" => kmax_eta = parse(&key, args.next()),
            "--nu" => nu = Some(parse(&key, args.next())),
            "--kf" => kf = parse(&key, args.next()),
            "--cfl" => cfl = parse(&key, args.next()),
            "--seed" => seed = parse(&key, args.next()),
            "--e0" => e0 = parse(&key, args.next()),
            "--k0" => k0 = parse(&key, args.next()),
            "--spin" => spin = parse(&key, args.next()),
            "--avg" => avg = parse(&key, args.next()),
            "--samples" => samples = parse(&key, args.next()),
            "--ck-range" => {
                let v: String = parse(&key, args.next());
                let (a, b) = v.split_once(',').expect("--ck-range lo,hi");
                ck_range = (a.parse().expect("lo"), b.parse().expect("hi"));
            }
            _ => panic!("unknown argument {key}"),
        }
    }
    let mut cfg = Dns3dConfig::for_resolution(n, eps, kmax_eta);
    if let Some(nu) = nu {
        cfg.viscosity = nu;
    }
    (cfg.forcing_k, cfg.cfl, cfg.seed, cfg.initial_energy, cfg.initial_k0) = (kf, cfl, seed, e0, k0);
    eprintln!("{cfg:?}, threads {}", rayon::current_num_threads());

    let (wall0, cpu0) = (Instant::now(), cpu_seconds());
    let mut dns = Dns3d::new(cfg.clone());
    let progress = |dns: &Dns3d, phase: &str| {
        let d = dns.diagnostics();
        eprintln!(
            "{phase} t={:7.2} E={:.4} eps={:.4} P={:.4} Re_lambda={:5.1} kmax_eta={:.3} T_L={:.3} steps={} wall={:.0}s",
            d.time,
            d.energy,
            d.dissipation,
            d.injection,
            d.re_lambda,
            d.kmax_eta,
            d.large_eddy_time,
            dns.steps(),
            wall0.elapsed().as_secs_f64()
        );
    };

    // Spin-up, in tenths of the current large-eddy time.
    let mut spun = 0.0;
    while spun < spin - 1e-9 {
        for _ in 0..10 {
            let tl = dns.diagnostics().large_eddy_time;
            dns.advance_to(dns.time() + 0.1 * tl);
            spun += 0.1;
        }
        progress(&dns, "spin");
    }

    // Stationary window: fixed sampling interval from the T_L at its start.
    let tl0 = dns.diagnostics().large_eddy_time;
    let t0 = dns.time();
    let steps0 = dns.steps();
    let (wall_w, cpu_w) = (Instant::now(), cpu_seconds());
    dns.reset_budget();
    let shells = dns.energy_spectrum().len();
    // The shell-averaged spectrum: free of the lattice's mode-count saw-tooth.
    let mut spec = vec![0.0; shells];
    let (mut count, mut inv_k, mut re_min, mut re_max) = (0usize, 0.0, f64::INFINITY, 0.0f64);
    let total = (avg * samples as f64).round() as usize;
    for s in 1..=total {
        dns.advance_to(t0 + s as f64 * tl0 / samples as f64);
        let d = dns.diagnostics();
        for (a, b) in spec.iter_mut().zip(dns.energy_spectrum_shell_averaged()) {
            *a += b;
        }
        inv_k += d.integral_scale * 2.0 * d.u_rms * d.u_rms / std::f64::consts::PI;
        (re_min, re_max) = (re_min.min(d.re_lambda), re_max.max(d.re_lambda));
        count += 1;
        if s % samples == 0 {
            progress(&dns, "avg ");
        }
    }
    let window_steps = dns.steps() - steps0;
    let (wall_window, cpu_window) = (wall_w.elapsed().as_secs_f64(), cpu_seconds() - cpu_w);
    let (wall_total, cpu_total) = (wall0.elapsed().as_secs_f64(), cpu_seconds() - cpu0);

    let b = dns.budget();
    let span = b.duration;
    let injection = b.injected / span;
    let dissipation = b.dissipated / span;
    let energy = b.energy_integral / span;
    let de = dns.energy() - b.energy_start;
    let nu = cfg.viscosity;
    let u_rms = (2.0 * energy / 3.0).sqrt();
    let lambda = (15.0 * nu * u_rms * u_rms / dissipation).sqrt();
    let eta = (nu.powi(3) / dissipation).powf(0.25);
    let l = std::f64::consts::PI / (2.0 * u_rms * u_rms) * inv_k / count as f64;
    spec.iter_mut().for_each(|e| *e /= count as f64);
    let compensated: Vec<f64> =
        spec.iter().enumerate().map(|(k, e)| dissipation.powf(-2.0 / 3.0) * (k as f64).powf(5.0 / 3.0) * e).collect();
    let (lo, hi) = (ck_range.0.max(1), ck_range.1.min(shells - 1));
    let ck = compensated[lo..=hi].iter().sum::<f64>() / (hi - lo + 1) as f64;
    let (kpeak, cmax) =
        compensated
            .iter()
            .enumerate()
            .skip(1)
            .fold((0, 0.0f64), |(bk, bv), (k, &v)| if v > bv { (k, v) } else { (bk, bv) });
    let points = n.pow(3);
    let summary = serde_json::json!({
        "n": n,
        "nu": nu,
        "eps_target": cfg.energy_injection,
        "forcing_k": cfg.forcing_k,
        "cfl": cfg.cfl,
        "seed": cfg.seed,
        "threads": rayon::current_num_threads(),
        "spin_up_large_eddy_times": spin,
        "window": { "start": t0, "duration": span, "large_eddy_times": span / tl0, "steps": window_steps, "samples": count },
        "injection_mean": injection,
        "dissipation_mean": dissipation,
        "injection_minus_dissipation_rel": (injection - dissipation) / injection,
        "energy_change_over_window_rel": de / (injection * span),
        "budget_closure_rel": (de - (b.injected - b.dissipated)) / b.injected,
        "energy_mean": energy,
        "u_rms": u_rms,
        "integral_scale": l,
        "taylor_microscale": lambda,
        "re_lambda": u_rms * lambda / nu,
        "re_lambda_instantaneous_range": [re_min, re_max],
        "eta": eta,
        "tau_eta": (nu / dissipation).sqrt(),
        "large_eddy_time": l / u_rms,
        "kmax_eta": dealias_kmax(n) * eta,
        "spectrum_shell_averaged": spec,
        "shell_modes": dns.shell_modes(),
        "compensated_spectrum": compensated,
        "k_eta": (0..shells).map(|k| k as f64 * eta).collect::<Vec<f64>>(),
        "kolmogorov_constant": { "estimate": ck, "shells": [lo, hi], "max": cmax, "max_shell": kpeak },
        "cost": {
            "steps": dns.steps(),
            "wall_s": wall_total,
            "cpu_s": cpu_total,
            "wall_ms_per_step": 1e3 * wall_window / window_steps as f64,
            "cpu_ms_per_step": 1e3 * cpu_window / window_steps as f64,
            "steps_per_large_eddy_time": window_steps as f64 / (span / tl0),
            "solver_bytes": dns.memory_bytes(),
            "solver_bytes_per_point": dns.memory_bytes() as f64 / points as f64,
            "peak_rss_bytes": peak_rss(),
        },
    });
    println!("{}", serde_json::to_string_pretty(&summary).expect("json"));
}
