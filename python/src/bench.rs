//! The Rust side of the Python benchmark (`bench/bench_vec.py`): core's
//! vector environments stepped with random directions, with no Python in
//! the loop, laid out and parallelised as a [`crate::batch::Batch`] is.

use std::time::Instant;

use pyo3::prelude::*;
use rand::Rng as _;
use rlflow_core::eval::start_episode;
use rlflow_core::rng;
use rlflow_core::vecenv::{AutoReset, StepOutput};

use crate::batch::{chunk_ranges, for_each_parallel};
use crate::envs::EnvHandle;

/// Wall seconds for `steps` decisions of `num_envs` agents of `env`:
/// per step, every chunk draws uniform directions in [-1, 1]^dim, steps and
/// observes, in parallel as a `Simulator` steps its chunks.
#[pyfunction]
pub fn bench_core(py: Python<'_>, env: &EnvHandle, num_envs: usize, steps: usize, seed: u64) -> f64 {
    py.detach(|| {
        let mut chunks: Vec<_> = chunk_ranges(num_envs.max(1), rayon::current_num_threads())
            .into_iter()
            .map(|r| {
                let mut venv = env.env.vec_env(r.len(), AutoReset::On, seed);
                for (j, i) in r.clone().enumerate() {
                    start_episode(venv.as_mut(), j, seed + i as u64, 0);
                }
                let (od, ad) = (venv.obs_dim(), venv.act_dim());
                let rng = rng::stream(seed, rng::purpose::POLICY + r.start as u64);
                (venv, vec![0.0; r.len() * od], vec![0.0; r.len() * ad], StepOutput::default(), rng)
            })
            .collect();
        let started = Instant::now();
        for _ in 0..steps {
            for_each_parallel(chunks.iter_mut().collect(), |(venv, obs, act, out, rng)| {
                act.iter_mut().for_each(|a| *a = rng.random_range(-1.0..1.0));
                venv.step(act, out);
                venv.observe(obs);
            });
        }
        started.elapsed().as_secs_f64()
    })
}
