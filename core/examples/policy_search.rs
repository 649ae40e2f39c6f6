//! How good can a deterministic policy of the actor's shape get? An upper
//! probe for a learner's score, independent of the learner: evolution
//! strategies (antithetic Gaussian perturbations, centred-rank fitness,
//! Adam ascent) on the saved actor's parameters, scored by the deterministic
//! policy itself, the quantity Table 3 reports.
//!
//! `cargo run --release -p rlflow-core --example policy_search -- MODEL.json
//! [GENERATIONS] [PAIRS] [EPISODES] [SIGMA] [LR]` (defaults 150 24 200 0.02
//! 0.01). TURB reads its record from `RLFLOW_DATA_DIR` (else the default
//! data directory); the search and its held-out checks use the training
//! split and the closing scores the test split, as Table 3 does.
//!
//! Every generation scores all its perturbations on the same `EPISODES`
//! fresh episodes (common random numbers: the ranks compare policies, not
//! starts). Every 10 generations the current parameters are scored on 1000
//! held-out episodes, and the best of those is scored at the end on the
//! standard 4000 evaluation episodes (seed 0), as is the starting model, so
//! the two final numbers are on the same episodes and neither chose them.
//! Prints one line per check and a closing JSON line.

use rand::Rng as _;
use rand::SeedableRng;
use rlflow_core::agent::Agent;
use rlflow_core::env::{EnvName, Environment, IfMissing, Split};
use rlflow_core::eval::{evaluate, EvalConfig};
use rlflow_core::model::Model;
use rlflow_core::nn::Adam;
use rlflow_core::paths;
use rlflow_core::rng::Rng;

/// `model`'s environment on `split` (TURB; the steady flows have one).
fn open(model: &Model, split: Split) -> Environment {
    let mut config = model.env.clone();
    if config.name == EnvName::Turb {
        config.set_split(split);
    }
    let dir = paths::data_dir(None);
    Environment::open(config, &dir, IfMissing::Fail, &mut |_| {}).unwrap_or_else(|e| panic!("{e}"))
}

fn arg<T: std::str::FromStr>(args: &[String], i: usize, default: T) -> T {
    args.get(i).map(|s| s.parse().unwrap_or_else(|_| panic!("argument {i} ({s}) does not parse"))).unwrap_or(default)
}

/// The deterministic score of `model` with its actor's parameters set to `params`.
fn score(env: &Environment, model: &Model, params: &[f64], episodes: usize, seed: u64) -> (f64, f64) {
    let mut agent = model.agent.clone();
    let Agent::Actor { actor, .. } = &mut agent else { panic!("policy_search needs an actor model (A2C or PPO)") };
    actor.params.copy_from_slice(params);
    let r = evaluate(env, agent.policy(env.config.dim()).as_ref(), &EvalConfig { episodes, seed, batch: 64 });
    (r.mean, r.ci95)
}

/// A standard normal draw (Box–Muller; the core has no distribution crate).
fn normal(rng: &mut Rng) -> f64 {
    let u: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
    let v: f64 = rng.random();
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let path = args.first().expect("usage: MODEL.json [GENERATIONS] [PAIRS] [EPISODES] [SIGMA] [LR]");
    let generations: usize = arg(&args, 1, 150);
    let pairs: usize = arg(&args, 2, 24);
    let episodes: usize = arg(&args, 3, 200);
    let sigma: f64 = arg(&args, 4, 0.02);
    let lr: f64 = arg(&args, 5, 0.01);
    let model = Model::from_bytes(&std::fs::read(path).expect("read the model")).expect("a model file");
    let env = open(&model, Split::Train);
    let judge = open(&model, Split::Test);
    let Agent::Actor { actor, .. } = &model.agent else { panic!("policy_search needs an actor model (A2C or PPO)") };
    let start = actor.params.clone();
    let n = start.len();

    let mut theta = start.clone();
    let mut adam = Adam::new(n, 1e-8);
    let held_out = |p: &[f64]| score(&env, &model, p, 1000, 7);
    let (mut best, mut best_theta) = (held_out(&theta).0, theta.clone());
    println!("generation 0 held-out {best:.4}");
    let mut rng = Rng::seed_from_u64(1);
    let mut eps = vec![0.0; pairs * n];
    for g in 1..=generations {
        eps.iter_mut().for_each(|e| *e = normal(&mut rng));
        let seed = 1_000 + g as u64;
        let mut fitness = Vec::with_capacity(2 * pairs);
        for i in 0..pairs {
            let e = &eps[i * n..(i + 1) * n];
            for sign in [1.0, -1.0] {
                let p: Vec<f64> = theta.iter().zip(e).map(|(t, e)| t + sign * sigma * e).collect();
                fitness.push(score(&env, &model, &p, episodes, seed).0);
            }
        }
        // Centred ranks in [−0.5, 0.5]: the step depends on the order of the
        // scores, not their scale, so one lucky episode set cannot dominate.
        let mut order: Vec<usize> = (0..fitness.len()).collect();
        order.sort_by(|&a, &b| fitness[a].total_cmp(&fitness[b]));
        let mut rank = vec![0.0; fitness.len()];
        for (r, &k) in order.iter().enumerate() {
            rank[k] = r as f64 / (fitness.len() - 1) as f64 - 0.5;
        }
        // The estimate of the score's gradient, negated: Adam descends.
        let mut descent = vec![0.0; n];
        for i in 0..pairs {
            let w = (rank[2 * i] - rank[2 * i + 1]) / (2.0 * pairs as f64 * sigma);
            descent.iter_mut().zip(&eps[i * n..(i + 1) * n]).for_each(|(d, e)| *d -= w * e);
        }
        adam.step(&mut theta, &descent, lr);
        let mean_f = fitness.iter().sum::<f64>() / fitness.len() as f64;
        let max_f = fitness.iter().cloned().fold(f64::MIN, f64::max);
        if g % 10 == 0 || g == generations {
            let h = held_out(&theta).0;
            if h > best {
                best = h;
                best_theta = theta.clone();
            }
            println!("generation {g} population mean {mean_f:.4} max {max_f:.4} held-out {h:.4} best {best:.4}");
        }
    }
    let (s0, c0) = score(&judge, &model, &start, 4000, 0);
    let (s1, c1) = score(&judge, &model, &best_theta, 4000, 0);
    let shift = best_theta.iter().zip(&start).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt()
        / start.iter().map(|a| a * a).sum::<f64>().sqrt();
    println!(
        "{{\"model\":\"{path}\",\"generations\":{generations},\"pairs\":{pairs},\"episodes\":{episodes},\"sigma\":{sigma},\"lr\":{lr},\"start_eval\":{s0},\"start_ci95\":{c0},\"searched_eval\":{s1},\"searched_ci95\":{c1},\"relative_shift\":{shift}}}"
    );
}
