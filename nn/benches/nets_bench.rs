//! Speed of the networks alone, at the learners' shapes: one training step
//! (forward, backward, clipped Adam) of the critic (obs → 100 → 100 → 1) and
//! of the actor (obs → 40 → 40 → dim), per sample, for the minibatch sizes
//! the presets use (PPO TGV/TURB 200 rows, ABC 20; A2C one row), through
//! the `f32` kernels on every instruction set this CPU has and through the
//! `f64` reference (`Mlp`, dgemm) the learners used before.
//!
//! Run with `cargo bench -p rlflow-nn --bench nets_bench`. Times are CPU
//! time of the benchmark thread, so other load on the machine inflates them
//! less than wall time would.

use std::hint::black_box;

use rand::Rng as _;
use rlflow_nn::net::write_row;
use rlflow_nn::{clip_grad_norm, Adam, Adam32, Isa, LastLayerInit, Mlp, Net, Workspace as RefWorkspace};
use rlflow_num::rng;

/// CPU time of this thread in seconds.
fn thread_cpu() -> f64 {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: a valid clock id and a valid out-pointer.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID) failed");
    t.tv_sec as f64 + 1e-9 * t.tv_nsec as f64
}

/// Best of `reps` of the CPU seconds `f` takes.
fn best_of(reps: usize, mut f: impl FnMut()) -> f64 {
    (0..reps)
        .map(|_| {
            let t = thread_cpu();
            f();
            thread_cpu() - t
        })
        .fold(f64::INFINITY, f64::min)
}

fn sample_mlp(sizes: &[usize]) -> Mlp {
    Mlp::new(sizes, LastLayerInit::Glorot, &mut rng::stream(1, 1))
}

/// Microseconds per sample of a fast training step at batch `m`.
fn fast_step(sizes: &[usize], m: usize, isa: Isa, steps: usize) -> f64 {
    let mut net = Net::from_mlp(&sample_mlp(sizes));
    net.set_isa(isa);
    let mut adam = Adam32::new(&net, 1e-5);
    let mut ws = net.workspace(m);
    let mut grad = net.zeros_like();
    let mut r = rng::stream(2, 2);
    let (s, n_in) = (net.in_stride(), net.n_in());
    let x: Vec<f64> = (0..m * n_in).map(|_| r.random_range(-1.0..1.0)).collect();
    let rows = ws.input_mut(m);
    for i in 0..m {
        write_row(&mut rows[i * s..(i + 1) * s], &x[i * n_in..(i + 1) * n_in]);
    }
    // A fixed output gradient of alternating sign: the step's cost without
    // the loss, and weights that stay where they are (a fitted target would
    // shrink the gradients, a fixed one drive the units into saturation).
    let (so, n_out) = (net.out_stride(), net.n_out());
    let d: Vec<f64> = (0..m * n_out).map(|_| r.random_range(-1.0..1.0) / m as f64).collect();
    let secs = best_of(3, || {
        for step in 0..steps {
            net.forward(&mut ws);
            let sign = if step % 2 == 0 { 1.0 } else { -1.0 };
            for (row, d) in ws.d_out_mut().chunks_exact_mut(so).zip(d.chunks_exact(n_out)) {
                for j in 0..n_out {
                    row[j] = (sign * d[j]) as f32;
                }
            }
            net.backward(&mut ws, &mut grad);
            adam.step(&mut net, &grad, 1e-4, 0.5);
        }
    });
    black_box(net.params());
    1e6 * secs / (steps * m) as f64
}

/// Microseconds per sample of the f64 reference step at batch `m`.
fn reference_step(sizes: &[usize], m: usize, steps: usize) -> f64 {
    let mut mlp = sample_mlp(sizes);
    let mut adam = Adam::new(mlp.params.len(), 1e-5);
    let mut ws = RefWorkspace::default();
    let mut grad = vec![0.0; mlp.params.len()];
    let mut r = rng::stream(2, 2);
    let x: Vec<f64> = (0..m * sizes[0]).map(|_| r.random_range(-1.0..1.0)).collect();
    let n_out = *sizes.last().unwrap();
    let mut d: Vec<f64> = (0..m * n_out).map(|_| r.random_range(-1.0..1.0) / m as f64).collect();
    let secs = best_of(3, || {
        for _ in 0..steps {
            black_box(mlp.forward(&x, m, &mut ws));
            d.iter_mut().for_each(|x| *x = -*x);
            grad.fill(0.0);
            mlp.backward(&d, &mut ws, &mut grad);
            clip_grad_norm(&mut grad, 0.5);
            adam.step(&mut mlp.params, &grad, 1e-4);
        }
    });
    black_box(&mlp.params);
    1e6 * secs / (steps * m) as f64
}

fn main() {
    let quick = !std::env::args().any(|a| a == "--bench");
    let shapes: [(&str, &[usize]); 2] =
        [("critic 2-100-100-1", &[2, 100, 100, 1]), ("actor 2-40-40-2", &[2, 40, 40, 2])];
    let batches = [200usize, 20, 1];
    let isas = Isa::available();
    // `--profile NAME BATCH`: only that fast step, long enough for a profiler.
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--profile") {
        let (name, m): (&str, usize) = (&args[i + 1], args[i + 2].parse().unwrap());
        let sizes = shapes.iter().find(|s| s.0.starts_with(name)).expect("critic or actor").1;
        let best = (0..15).map(|_| fast_step(sizes, m, Isa::detect(), 100_000 / m)).fold(f64::INFINITY, f64::min);
        println!("{best:.3} µs per sample");
        return;
    }
    if quick {
        assert!(fast_step(shapes[0].1, 3, Isa::detect(), 2) > 0.0);
        println!("nets_bench: smoke run only (use cargo bench for figures)");
        return;
    }
    println!("One training step (forward + backward + clipped Adam), µs per sample, thread CPU time:");
    print!("{:>20} {:>6}", "network", "batch");
    for isa in &isas {
        print!(" {:>10}", format!("{isa:?}"));
    }
    println!(" {:>10} {:>8}", "f64 ref", "speed-up");
    for (name, sizes) in shapes {
        for m in batches {
            // About 0.1 s per measurement (the f64 path's m = 1 takes longer).
            let steps = if m == 1 { 20_000 } else { 300_000 / m };
            print!("{name:>20} {m:>6}");
            let mut best = f64::INFINITY;
            for &isa in &isas {
                let steps = if isa == Isa::Portable { (steps / 20).max(2) } else { steps };
                let us = fast_step(sizes, m, isa, steps);
                best = best.min(us);
                print!(" {us:>10.3}");
            }
            let r = reference_step(sizes, m, steps);
            println!(" {r:>10.3} {:>7.1}×", r / best);
        }
    }
}
