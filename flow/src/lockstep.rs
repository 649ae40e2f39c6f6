//! Seeds in lockstep: several independent runs on one thread, whose flows are
//! stepped together so that their agents share the vector units.
//!
//! A learner with one agent (A2C, QL) or a few (PPO in ABC and TURB: 10)
//! fills one or two of a flow kernel's vectors, most of their lanes idle, and
//! a decision's RK4 substeps are a latency-bound chain. [`run`] takes several
//! such runs (typically one per seed of the same experiment) and runs each
//! as a coroutine on the calling thread. Whenever a run's batch of agents
//! ([`crate::vecenv::VecEnv`]) is about to advance the flow, it hands the
//! advance to the driver and suspends; once every run has either handed one
//! over or finished, the driver advances all the batches that may share a
//! kernel ([`JointStep::joins`]: same type, configuration and flow) as one
//! swarm, and resumes them in order.
//!
//! Nothing else is shared or reordered. Each run keeps its own networks,
//! random streams and batch; the flow kernels compute every agent lane by
//! lane (each kernel reproduces the one-agent reference bit for bit,
//! whatever its neighbours), so each run's results are bit-identical to the
//! same run alone. Work a run interleaves with its substeps
//! ([`Interleave`], A2C's critic step) is interleaved with the joint
//! substeps, piece by piece in the run's own order.
//!
//! Why coroutines: the learners stay as they are (a learner does not know
//! whether it runs alone), and a switch costs nanoseconds, where threads
//! meeting at a barrier would cost microseconds per decision and a core each.
//! The crate `corosensei` provides them (stackful, on x86-64 and aarch64).

use std::any::Any;
use std::cell::Cell;
use std::ptr::NonNull;

use corosensei::stack::DefaultStack;
use corosensei::{Coroutine, CoroutineResult, Yielder};

use crate::flow::Interleave;

/// Stack of each run's coroutine (reserved address space; pages are only
/// touched as used). A training run, its learner and its evaluator.
const STACK_BYTES: usize = 16 << 20;

/// A batch of agents whose flow advance may be done by the driver, jointly
/// with others. Implemented by [`crate::vecenv::VecEnv`].
pub trait JointStep {
    fn as_any(&self) -> &dyn Any;
    fn as_any_mut(&mut self) -> &mut dyn Any;
    /// Whether `other` may be advanced in one swarm with `self`: the same
    /// dimension, flow and integration (so one kernel call serves both).
    fn joins(&self, other: &dyn JointStep) -> bool;
    /// Advance the agents of `self` and of every batch of `others` (each
    /// accepted by [`Self::joins`]) by one decision's substeps, as one swarm,
    /// with `work` interleaved; each batch ends as if advanced alone.
    fn advance_together(&mut self, others: &mut [&mut dyn JointStep], work: Option<&mut dyn Interleave>);
}

/// What a suspended run asks of the driver: advance this batch, with this
/// work interleaved. The pointers borrow from the run's stack, which stays
/// put while the run is suspended.
struct Request {
    env: *mut dyn JointStep,
    work: Option<*mut dyn Interleave>,
}

type RunYielder = Yielder<(), Request>;

thread_local! {
    /// The yielder of the run executing on this thread, if it is one of [`run`]'s.
    static CURRENT: Cell<Option<NonNull<RunYielder>>> = const { Cell::new(None) };
}

/// Whether the calling code is a run of [`run`] (whose advances go to the driver).
pub fn active() -> bool {
    CURRENT.with(Cell::get).is_some()
}

/// Hand the advance of `env` (and `work`) to the driver and wait until it
/// is done. Only for [`active`] callers.
pub(crate) fn hand_over(env: &mut dyn JointStep, work: Option<&mut dyn Interleave>) {
    let Some(y) = CURRENT.with(Cell::get) else {
        unreachable!("hand_over outside a lockstep run");
    };
    // SAFETY (lifetime erasure): the driver dereferences these pointers only
    // while this run is suspended inside `suspend` below, where `env` and
    // `work` are still borrowed by this frame; it drops them before resuming.
    let request = unsafe {
        Request {
            env: std::mem::transmute::<*mut dyn JointStep, *mut dyn JointStep>(env as *mut dyn JointStep),
            work: work.map(|w| {
                std::mem::transmute::<*mut (dyn Interleave + '_), *mut (dyn Interleave + 'static)>(
                    w as *mut dyn Interleave,
                )
            }),
        }
    };
    // SAFETY: `CURRENT` holds this coroutine's own yielder, which lives as
    // long as the coroutine (the body set it; the driver restores it only
    // around its own code).
    unsafe { y.as_ref() }.suspend(request);
    // Back in this run: other runs (or the driver) ran in between.
    CURRENT.with(|c| c.set(Some(y)));
}

/// What a lockstep [`run`] did, for tests and benches.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stats {
    /// Advances handed over by the runs.
    pub advances: u64,
    /// Kernel calls that made them (advances that joined count once).
    pub kernel_calls: u64,
}

/// Run `jobs` as runs in lockstep on this thread (module docs) and return
/// their results in order. Each job's result is the one it would give run
/// alone. A panic in a job propagates (the other runs are unwound).
///
/// Zero or one job runs directly, with no coroutine.
pub fn run<'a, T>(jobs: Vec<Box<dyn FnOnce() -> T + 'a>>) -> Vec<T> {
    run_with_stats(jobs).0
}

/// [`run`], also saying how many advances joined.
pub fn run_with_stats<'a, T>(jobs: Vec<Box<dyn FnOnce() -> T + 'a>>) -> (Vec<T>, Stats) {
    let mut stats = Stats::default();
    if jobs.len() <= 1 {
        return (jobs.into_iter().map(|job| job()).collect(), stats);
    }
    let outer = CURRENT.with(Cell::get);
    // Puts the caller's run (if any) back as current however this returns:
    // a panic out of `resume` skips the restore after it, and a stale
    // yielder left current would be resumed into by the next batch that
    // steps on this thread. Declared before `runs`, so dropped after them.
    struct Restore(Option<NonNull<RunYielder>>);
    impl Drop for Restore {
        fn drop(&mut self) {
            CURRENT.with(|c| c.set(self.0));
        }
    }
    let _restore = Restore(outer);
    let mut runs: Vec<Option<Coroutine<(), Request, T>>> = jobs
        .into_iter()
        .map(|job| {
            let stack = DefaultStack::new(STACK_BYTES).expect("reserving a coroutine stack");
            let body = move |y: &RunYielder, ()| {
                CURRENT.with(|c| c.set(Some(NonNull::from(y))));
                job()
            };
            // SAFETY: every coroutine is driven to completion or dropped
            // (unwinding it) before this function returns, while everything
            // `job` borrows (lifetime 'a) is still alive; none is forgotten.
            Some(unsafe { Coroutine::with_stack_unchecked(stack, body) })
        })
        .collect();
    let mut results: Vec<Option<T>> = runs.iter().map(|_| None).collect();
    let mut pending: Vec<Request> = Vec::with_capacity(runs.len());
    loop {
        for (slot, result) in runs.iter_mut().zip(results.iter_mut()) {
            let Some(co) = slot else { continue };
            let r = co.resume(());
            CURRENT.with(|c| c.set(outer));
            match r {
                CoroutineResult::Yield(request) => pending.push(request),
                CoroutineResult::Return(value) => {
                    *result = Some(value);
                    *slot = None;
                }
            }
        }
        if pending.is_empty() {
            break;
        }
        stats.advances += pending.len() as u64;
        stats.kernel_calls += advance(&mut pending);
    }
    (results.into_iter().map(|r| r.expect("every run returned")).collect(), stats)
}

/// Advance every pending request, those that join in one swarm each, and
/// empty `pending`; returns the number of swarms advanced.
fn advance(pending: &mut Vec<Request>) -> u64 {
    let mut calls = 0;
    while !pending.is_empty() {
        calls += 1;
        let leader = pending.remove(0);
        // SAFETY: each request's run is suspended in `hand_over`, so its
        // batch and work are alive and borrowed by nothing else; the
        // requests come from distinct runs, so they do not alias.
        let leader_env = unsafe { &mut *leader.env };
        let mut members: Vec<&mut dyn JointStep> = Vec::new();
        let mut works: Vec<&mut dyn Interleave> = Vec::new();
        works.extend(leader.work.map(|w| unsafe { &mut *w }));
        let mut i = 0;
        while i < pending.len() {
            // SAFETY: as above.
            let other = unsafe { &mut *pending[i].env };
            if leader_env.joins(other) {
                let r = pending.remove(i);
                members.push(other);
                works.extend(r.work.map(|w| unsafe { &mut *w }));
            } else {
                i += 1;
            }
        }
        if works.is_empty() {
            leader_env.advance_together(&mut members, None);
        } else {
            leader_env.advance_together(&mut members, Some(&mut Chain(works)));
        }
    }
    calls
}

/// Several runs' interleaved work as one: each piece of each, in turn.
struct Chain<'a>(Vec<&'a mut dyn Interleave>);

impl Interleave for Chain<'_> {
    fn run(&mut self, piece: usize, pieces: usize) {
        for w in &mut self.0 {
            w.run(piece, pieces);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{EnvConfig, EnvName, Environment};
    use crate::vecenv::{AutoReset, StepOutput};

    /// `decisions` steps of `n` agents swimming up; the final positions.
    fn swim(name: EnvName, n: usize, decisions: usize, seed: u64) -> Vec<Vec<f64>> {
        let env = Environment::analytic(EnvConfig::preset(name)).unwrap();
        let mut venv = env.vec_env(n, AutoReset::On, seed);
        let dim = venv.act_dim();
        let up: Vec<f64> = (0..n * dim).map(|k| if k % dim == dim - 1 { 1.0 } else { 0.1 }).collect();
        let mut out = StepOutput::default();
        for _ in 0..decisions {
            venv.step(&up, &mut out);
        }
        (0..n).map(|i| venv.position(i)).collect()
    }

    #[test]
    fn runs_of_other_flows_advance_apart_and_each_as_alone() {
        type Job = Box<dyn FnOnce() -> Vec<Vec<f64>>>;
        let jobs: Vec<Job> = vec![
            Box::new(|| swim(EnvName::Tgv, 3, 12, 1)),
            Box::new(|| swim(EnvName::Abc, 2, 12, 2)),
            Box::new(|| swim(EnvName::Tgv, 1, 7, 3)),
        ];
        let (got, stats) = run_with_stats(jobs);
        assert_eq!(got, [swim(EnvName::Tgv, 3, 12, 1), swim(EnvName::Abc, 2, 12, 2), swim(EnvName::Tgv, 1, 7, 3)]);
        // Rounds 1–7: the two TGV runs in one call, ABC in another; then TGV alone and ABC.
        assert_eq!(stats, Stats { advances: 12 + 12 + 7, kernel_calls: 7 * 2 + 5 * 2 });
    }

    #[test]
    fn a_panic_in_one_run_unwinds_the_others_and_reaches_the_caller() {
        use std::sync::atomic::{AtomicBool, Ordering};
        static DROPPED: AtomicBool = AtomicBool::new(false);
        struct Guard;
        impl Drop for Guard {
            fn drop(&mut self) {
                DROPPED.store(true, Ordering::SeqCst);
            }
        }
        let caught = std::panic::catch_unwind(|| {
            type Job = Box<dyn FnOnce() -> usize>;
            let jobs: Vec<Job> = vec![
                Box::new(|| {
                    let _guard = Guard;
                    swim(EnvName::Tgv, 1, 50, 1).len()
                }),
                Box::new(|| {
                    swim(EnvName::Tgv, 1, 3, 2);
                    panic!("a run failed");
                }),
            ];
            run(jobs)
        });
        assert!(caught.is_err(), "the panic reached the caller");
        assert!(DROPPED.load(Ordering::SeqCst), "the suspended run was unwound");
        assert!(!active(), "no run is current after the driver returned");
    }
}
