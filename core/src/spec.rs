//! What a training run is: the request a user makes, the one place where it
//! is resolved into typed configs, and the one set of defaults and limits.
//!
//! A [`TrainSpec`] is what crosses the system (CLI flags, a REST body, a
//! stored job): names, a seed, a budget and typed [`Overrides`] (read from
//! `KEY=VALUE` text or JSON once, at the edge).
//! [`TrainSpec::resolve`] turns it, once, into a [`ResolvedSpec`] — the
//! environment's and the algorithm's configs with every override applied and
//! checked, the budget, the best-agent rule — and everything that runs a job
//! takes that. Bad input is refused here with a message that names the bad
//! value and what is allowed; nothing downstream parses a string again.
//!
//! The constants below are the project's defaults and limits; every binary
//! refers to them rather than writing its own.

use std::fmt;
use std::str::FromStr;

use crate::algo::ql::Decay;
use crate::algo::{Algo, AlgoConfig, AlgoOverrides};
pub use crate::algo::{MAX_LEARNING_RATE, MAX_REAL};
use crate::env::{EnvConfig, EnvName, PaperEnv, Split};
pub use crate::overrides::{OverrideError, Overrides, TRAIN_ENV_KEYS};

/// Why a spec, a rule, a variant or options were refused: a message that
/// names the bad value and what is allowed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct SpecError(pub String);

impl From<String> for SpecError {
    fn from(s: String) -> Self {
        SpecError(s)
    }
}

impl From<OverrideError> for SpecError {
    fn from(e: OverrideError) -> Self {
        SpecError(e.0)
    }
}

impl From<&str> for SpecError {
    fn from(s: &str) -> Self {
        SpecError(s.to_string())
    }
}

/// Largest training budget a spec may ask for: 10⁹ episodes, a thousand
/// times the paper's 10⁶.
pub const MAX_EPISODES: u64 = 1_000_000_000;
/// Most seeds in one experiment.
pub const MAX_SEEDS: u32 = 100;
/// Seeds of one experiment that a worker trains together in lockstep, for
/// the learners where it pays (`Algo::lockstep_pays`): the protocols' ten
/// seeds per cell. Cost projections count those learners' seeds this way.
pub const DEFAULT_LOCKSTEP_SEEDS: usize = 10;
/// Largest seed value (seeds are stored as SQLite integers, which are signed).
pub const MAX_SEED: u64 = i64::MAX as u64;
/// Most configurations of one sweep (a grid's size, or a random search's sample).
pub const MAX_SWEEP_CONFIGS: usize = 256;
/// Most parameters one sweep varies.
pub const MAX_SWEEP_PARAMS: usize = 16;
/// Most jobs of one experiment (configurations × seeds).
pub const MAX_EXPERIMENT_JOBS: u64 = 1000;
/// Most episodes of one evaluation (the paper's Table 3 uses a few thousand).
pub const MAX_EVAL_EPISODES: usize = 10_000_000;

/// Default episodes between two points of the learning curve.
pub const DEFAULT_CURVE_EVERY: u64 = 100;
/// Default episodes between two checkpoints.
pub const DEFAULT_CHECKPOINT_EVERY: u64 = 5000;
/// Default episodes of the final deterministic evaluation (the paper's Table 3).
pub const DEFAULT_EVAL_EPISODES: usize = 4000;

/// Window of the learning curve's moving average (the paper's Fig. 4).
pub const CURVE_WINDOW: usize = 1000;

/// Whose hyperparameters a run starts from.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Variant {
    /// The paper's text and tables (the default, and Table 3's).
    #[default]
    Paper,
    /// What the authors' released code did where it departs from the text
    /// (see [`Variant::overrides`]); defined only for the cells where it does.
    Authors,
}

impl Variant {
    pub const ALL: [Variant; 2] = [Variant::Paper, Variant::Authors];

    pub fn as_str(self) -> &'static str {
        match self {
            Variant::Paper => "paper",
            Variant::Authors => "authors",
        }
    }

    /// The overrides that make this variant of `(algo, env)` out of the
    /// paper's preset, and the best-agent rule it implies (`None`: the
    /// paper's). `Err` names the cells where the variant exists.
    ///
    /// The authors' released code (public repository C0PEP0D/RLfl0w) differs
    /// from the paper's text in these configurable ways:
    /// - Q-learning: ε is multiplied by `1 − e/(E−1)` at every step of
    ///   episode `e` (so it is ≈ 0 after a few hundred episodes) and the
    ///   learning rate is never annealed;
    /// - A2C in TURB decides every 0.1 (50 decisions of 10 substeps);
    /// - PPO in TURB runs 1000 environments of 100 steps with γ = 0.999 and
    ///   keeps the final, fully annealed agent.
    pub fn overrides(self, algo: Algo, env: EnvName) -> Result<(Overrides, Option<BestRule>), SpecError> {
        let mut o = Overrides::none(algo);
        match (self, &mut o.algo, env) {
            (Variant::Paper, _, _) => Ok((o, None)),
            (Variant::Authors, AlgoOverrides::Ql(q), _) => {
                (q.epsilon_decay, q.lr_decay) = (Some(Decay::Compound), Some(Decay::Constant));
                Ok((o, None))
            }
            // The decision interval keeps the episode's duration: 50 decisions.
            (Variant::Authors, AlgoOverrides::A2c(_), EnvName::Turb) => {
                o.env.decision_interval = Some(0.1);
                Ok((o, None))
            }
            (Variant::Authors, AlgoOverrides::Ppo(p), EnvName::Turb) => {
                (p.n_envs, p.rollout, p.gamma) = (Some(1000), Some(100), Some(0.999));
                Ok((o, Some(BestRule::Final)))
            }
            (Variant::Authors, _, _) => Err(SpecError(format!(
                "no authors' variant of {algo} {env} (it exists for ql in every env, a2c TURB and ppo TURB)"
            ))),
        }
    }
}

impl fmt::Display for Variant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Variant {
    type Err = SpecError;
    fn from_str(s: &str) -> Result<Self, SpecError> {
        match s.trim().to_ascii_lowercase().as_str() {
            "paper" => Ok(Variant::Paper),
            "authors" => Ok(Variant::Authors),
            _ => Err(SpecError(format!("unknown variant {s:?} (expected paper or authors)"))),
        }
    }
}

/// Which agent of a run is "the best agent" that Table 3 evaluates.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
#[serde(tag = "rule", rename_all = "snake_case")]
pub enum BestRule {
    /// The agent at the peak of the learning curve: the 1000-episode moving
    /// average of the (stochastic) training score. The default.
    #[default]
    CurvePeak,
    /// Every `every` training episodes, the current policy is evaluated
    /// deterministically on `episodes` training-split episodes (the same
    /// starts each time); the agent with the best such score is kept. This is
    /// the paper's "highest performance at any point during training" read
    /// with its own deterministic measure.
    EvalPeak {
        #[cfg_attr(feature = "openapi", schema(minimum = 1, maximum = 1_000_000_000))]
        every: u64,
        #[cfg_attr(feature = "openapi", schema(minimum = 1, maximum = 100_000))]
        episodes: usize,
    },
    /// The agent at the end of training (the authors' TURB PPO).
    Final,
}

impl BestRule {
    /// Default period and size of [`BestRule::EvalPeak`]'s evaluations.
    pub const EVAL_EVERY: u64 = 10_000;
    pub const EVAL_EPISODES: usize = 500;

    /// Check the numbers of the rule.
    pub fn validate(&self) -> Result<(), SpecError> {
        if let BestRule::EvalPeak { every, episodes } = *self {
            if !(1..=MAX_EPISODES).contains(&every) {
                return Err(SpecError(format!(
                    "invalid eval_peak period {every} (expected an integer in [1, {MAX_EPISODES}])"
                )));
            }
            if !(1..=100_000).contains(&episodes) {
                return Err(SpecError(format!(
                    "invalid eval_peak episodes {episodes} (expected an integer in [1, 100000])"
                )));
            }
        }
        Ok(())
    }
}

impl fmt::Display for BestRule {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BestRule::CurvePeak => f.write_str("curve_peak"),
            BestRule::EvalPeak { every, episodes } => write!(f, "eval_peak:{every}:{episodes}"),
            BestRule::Final => f.write_str("final"),
        }
    }
}

impl FromStr for BestRule {
    type Err = SpecError;
    /// `curve_peak`, `final`, or `eval_peak[:EVERY[:EPISODES]]`.
    fn from_str(s: &str) -> Result<Self, SpecError> {
        let bad = || {
            SpecError(format!(
                "unknown best-agent rule {s:?} (expected curve_peak, final or eval_peak[:EVERY[:EPISODES]], e.g. eval_peak:10000:500)"
            ))
        };
        let t = s.trim().to_ascii_lowercase();
        let mut parts = t.split(':');
        let rule = match parts.next().unwrap_or("") {
            "curve_peak" | "curve" => BestRule::CurvePeak,
            "final" => BestRule::Final,
            "eval_peak" | "eval" => {
                let every = match parts.next() {
                    Some(p) => p.parse().map_err(|_| bad())?,
                    None => Self::EVAL_EVERY,
                };
                let episodes = match parts.next() {
                    Some(p) => p.parse().map_err(|_| bad())?,
                    None => Self::EVAL_EPISODES,
                };
                BestRule::EvalPeak { every, episodes }
            }
            _ => return Err(bad()),
        };
        if parts.next().is_some() || (!matches!(rule, BestRule::EvalPeak { .. }) && t.contains(':')) {
            return Err(bad());
        }
        rule.validate()?;
        Ok(rule)
    }
}

/// One training run as asked for: (algorithm, environment, seed), its budget,
/// overrides, variant and best-agent rule. This is what is stored and sent.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "TrainSpecDoc", into = "TrainSpecDoc")]
pub struct TrainSpec {
    pub algo: Algo,
    pub env: EnvName,
    pub seed: u64,
    /// Training budget in episodes; `None` takes [`default_episodes`].
    pub episodes: Option<u64>,
    /// Environment keys (`v`, `dt`, …) and the algorithm's
    /// hyperparameters, typed, applied over the variant's.
    pub overrides: Overrides,
    /// Whose hyperparameters to start from. Default: the paper's.
    pub variant: Variant,
    /// Which agent is the result; `None` takes the variant's (the paper's
    /// is [`BestRule::CurvePeak`]).
    pub best: Option<BestRule>,
}

/// [`TrainSpec`] as JSON: its overrides an object of the set keys (a list
/// of `[KEY, VALUE]` pairs in specs stored before they were typed).
#[derive(serde::Serialize, serde::Deserialize)]
struct TrainSpecDoc {
    algo: Algo,
    env: EnvName,
    seed: u64,
    episodes: Option<u64>,
    #[serde(default)]
    overrides: serde_json::Value,
    #[serde(default)]
    variant: Variant,
    #[serde(default)]
    best: Option<BestRule>,
}

impl TryFrom<TrainSpecDoc> for TrainSpec {
    type Error = SpecError;
    fn try_from(d: TrainSpecDoc) -> Result<Self, SpecError> {
        let overrides = Overrides::from_json(d.algo, &d.overrides)?;
        Ok(Self {
            algo: d.algo,
            env: d.env,
            seed: d.seed,
            episodes: d.episodes,
            overrides,
            variant: d.variant,
            best: d.best,
        })
    }
}

impl From<TrainSpec> for TrainSpecDoc {
    fn from(s: TrainSpec) -> Self {
        Self {
            algo: s.algo,
            env: s.env,
            seed: s.seed,
            episodes: s.episodes,
            overrides: s.overrides.to_json(),
            variant: s.variant,
            best: s.best,
        }
    }
}

impl TrainSpec {
    /// A spec of the paper's preset with no overrides.
    pub fn new(algo: Algo, env: EnvName, seed: u64, episodes: Option<u64>) -> Self {
        Self { algo, env, seed, episodes, overrides: Overrides::none(algo), variant: Variant::Paper, best: None }
    }

    /// This spec with `KEY=VALUE` overrides read from text (for tests,
    /// examples and benches that write them inline).
    pub fn with_overrides<K: AsRef<str>, V: AsRef<str>>(
        mut self,
        pairs: impl IntoIterator<Item = (K, V)>,
    ) -> Result<Self, SpecError> {
        let more = Overrides::parse(self.algo, pairs)?;
        self.overrides.merge(&more);
        Ok(self)
    }

    /// Resolve the spec into typed configs, checking everything.
    pub fn resolve(&self) -> Result<ResolvedSpec, SpecError> {
        self.check_identity()?;
        let budget = match self.episodes {
            None => default_episodes(self.algo, self.env),
            Some(n) if (1..=MAX_EPISODES).contains(&n) => n,
            Some(n) => {
                return Err(SpecError(format!("invalid episodes {n} (expected an integer in [1, {MAX_EPISODES}])")))
            }
        };
        let mut env = EnvConfig::preset(self.env);
        env.set_split(Split::Train);
        let mut algo = AlgoConfig::preset_for_budget(self.algo, self.env, budget);
        let (mut all, variant_best) = self.variant.overrides(self.algo, self.env)?;
        all.merge(&self.overrides);
        all.env.apply(&mut env).map_err(|e| e.to_string())?;
        all.algo.apply_to(&mut algo);
        let best = self.best.or(variant_best).unwrap_or_default();
        self.with_resolution(Resolution { env, algo, budget, best })
    }

    /// This spec run with a resolution made earlier (stored when its
    /// experiment was submitted, or received with a leased job), checked
    /// as a whole since it was read back rather than built here: it must
    /// be of this spec's algorithm, environment, budget and rule, with
    /// every value within its bound and every combination allowed.
    pub fn with_resolution(&self, r: Resolution) -> Result<ResolvedSpec, SpecError> {
        self.check_identity()?;
        let Resolution { env, algo, budget, best } = r;
        if algo.algo() != self.algo || env.name != self.env {
            return Err(SpecError(format!(
                "a resolution of {} {} does not apply to {} {}",
                algo.algo(),
                env.name,
                self.algo,
                self.env
            )));
        }
        if !(1..=MAX_EPISODES).contains(&budget) || self.episodes.is_some_and(|n| n != budget) {
            return Err(SpecError(format!(
                "invalid resolved budget {budget} (expected the spec's, an integer in [1, {MAX_EPISODES}])"
            )));
        }
        if self.best.is_some_and(|b| b != best) {
            return Err(SpecError(format!("the resolved rule {best} is not the spec's")));
        }
        algo.check_whole().map_err(SpecError)?;
        env.validate_scored().map_err(|e| e.to_string())?;
        check_work(&algo, &env)?;
        best.validate()?;
        Ok(ResolvedSpec { spec: self.clone(), env, algo, budget, best })
    }

    /// What every run of this spec needs, resolved or not: a seed in range
    /// and overrides of its own algorithm.
    fn check_identity(&self) -> Result<(), SpecError> {
        if self.seed > MAX_SEED {
            return Err(SpecError(format!("invalid seed {} (expected an integer in [0, {MAX_SEED}])", self.seed)));
        }
        if self.overrides.algo.algo() != self.algo {
            return Err(SpecError(format!(
                "overrides of {} do not apply to {}",
                self.overrides.algo.algo(),
                self.algo
            )));
        }
        Ok(())
    }
}

/// Most RK4 steps of one learner decision (`n_envs × substeps`; the paper's
/// most is 10⁴, PPO in TGV): one decision is also how long a stop may wait.
pub const MAX_DECISION_STEPS: u64 = 10_000_000;
/// Most samples in one PPO update (`n_envs × rollout`; the authors' TURB PPO
/// uses 10⁵).
pub const MAX_PPO_BATCH: u64 = 1_000_000;
/// Most sample passes of one PPO update (`epochs × n_envs × rollout`; the
/// authors' TURB PPO makes 4·10⁵).
pub const MAX_PPO_PASSES: u64 = 10_000_000;

/// Check what single keys cannot: the work of one decision and of one
/// update, so that a run cannot stall on one step.
fn check_work(algo: &AlgoConfig, env: &EnvConfig) -> Result<(), SpecError> {
    let n_envs = match algo {
        AlgoConfig::Ql(c) => c.n_envs,
        AlgoConfig::A2c(c) => c.n_envs,
        AlgoConfig::Ppo(c) => c.n_envs,
        AlgoConfig::Gsurf(c) => c.ppo.n_envs,
        AlgoConfig::Sac(c) => c.n_envs,
        AlgoConfig::Td3(c) => c.n_envs,
    } as u64;
    let steps = n_envs * env.substeps() as u64;
    if steps > MAX_DECISION_STEPS {
        return Err(SpecError(format!(
            "invalid n_envs {n_envs}: {n_envs} agents × {} RK4 steps per decision make {steps} steps per decision              (at most {MAX_DECISION_STEPS})",
            env.substeps()
        )));
    }
    let ppo = match algo {
        AlgoConfig::Ppo(c) => Some(c),
        AlgoConfig::Gsurf(c) => Some(&c.ppo),
        _ => None,
    };
    if let Some(c) = ppo {
        let batch = c.n_envs as u64 * c.rollout as u64;
        if batch > MAX_PPO_BATCH {
            return Err(SpecError(format!(
                "invalid n_envs {} × rollout {} = {batch} samples per update (at most {MAX_PPO_BATCH})",
                c.n_envs, c.rollout
            )));
        }
        let passes = batch * c.epochs as u64;
        if passes > MAX_PPO_PASSES {
            return Err(SpecError(format!(
                "invalid epochs {}: {} epochs × {batch} samples = {passes} sample passes per update (at most {MAX_PPO_PASSES})",
                c.epochs, c.epochs
            )));
        }
    }
    Ok(())
}

/// A spec resolved: what a run actually trains.
#[derive(Debug, Clone, PartialEq)]
pub struct ResolvedSpec {
    /// The spec as asked for (its identity: checkpoints belong to it).
    pub spec: TrainSpec,
    /// The environment, on the train split, with every override applied.
    pub env: EnvConfig,
    /// The algorithm's hyperparameters, with every override applied.
    pub algo: AlgoConfig,
    /// Training budget in episodes.
    pub budget: u64,
    /// Which agent is the result.
    pub best: BestRule,
}

impl ResolvedSpec {
    /// The resolution alone, to store or send with the spec.
    pub fn resolution(&self) -> Resolution {
        Resolution { env: self.env.clone(), algo: self.algo.clone(), budget: self.budget, best: self.best }
    }
}

/// What a [`TrainSpec`] resolves to, without the spec: the environment and
/// the learner's hyperparameters with every override applied, the budget
/// and the best-agent rule. The server stores one per configuration when an
/// experiment is submitted and leases it with each job
/// ([`TrainSpec::with_resolution`] checks it back), so that a queued job
/// runs the configuration it was submitted with even if the presets in the
/// code change before it runs: the spec is resolved once.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Resolution {
    pub env: EnvConfig,
    pub algo: AlgoConfig,
    pub budget: u64,
    pub best: BestRule,
}

/// How a run reports and evaluates, independent of the science.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainOptions {
    /// Emit a curve point every this many finished episodes. Default [`DEFAULT_CURVE_EVERY`].
    pub curve_every: u64,
    /// Emit a checkpoint every this many finished episodes. Default [`DEFAULT_CHECKPOINT_EVERY`].
    pub checkpoint_every: u64,
    /// Episodes for the final evaluation of the best agent (0: none).
    /// Default [`DEFAULT_EVAL_EPISODES`].
    pub eval_episodes: usize,
    /// Also evaluate the agent every other best-agent rule would keep
    /// (the curve peak, the final agent, and the eval peak when the spec's
    /// rule is it), to compare rules on the same run. Default: false.
    #[serde(default)]
    pub compare_rules: bool,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            curve_every: DEFAULT_CURVE_EVERY,
            checkpoint_every: DEFAULT_CHECKPOINT_EVERY,
            eval_episodes: DEFAULT_EVAL_EPISODES,
            compare_rules: false,
        }
    }
}

impl TrainOptions {
    /// Check every count against its limit.
    pub fn validate(&self) -> Result<(), SpecError> {
        for (name, v) in [("curve_every", self.curve_every), ("checkpoint_every", self.checkpoint_every)] {
            if !(1..=MAX_EPISODES).contains(&v) {
                return Err(SpecError(format!("invalid {name} {v} (expected an integer in [1, {MAX_EPISODES}])")));
            }
        }
        if self.eval_episodes > MAX_EVAL_EPISODES {
            return Err(SpecError(format!(
                "invalid eval_episodes {} (expected an integer in [0, {MAX_EVAL_EPISODES}])",
                self.eval_episodes
            )));
        }
        Ok(())
    }
}

/// The default budget of (algorithm, environment), in episodes.
///
/// The paper trains 10⁶ episodes and shows that PPO has converged after
/// about 10⁵ (Fig. 4). These budgets reach the paper's PPO scores here
/// (docs/science.md, Table 3 and "How fast κ sharpens": they are the long
/// anchors of `ppo::KAPPA_LR_ANCHORS`) at a fraction of that, a few
/// CPU-minutes a seed; QL and A2C get the same number of episodes, so the
/// comparison between algorithms is fair. Pass `episodes` explicitly for
/// the paper's 10⁶.
pub fn default_episodes(algo: Algo, env: EnvName) -> u64 {
    let _ = algo;
    match env.learners() {
        PaperEnv::Tgv => 100_000,
        PaperEnv::Abc => 20_000,
        PaperEnv::Turb => 20_000,
    }
}

/// A short budget for `reproduce --quick`: a few minutes for the whole grid,
/// long enough that PPO already stands above QL and A2C.
pub fn quick_episodes(algo: Algo, env: EnvName) -> u64 {
    let _ = algo;
    match env.learners() {
        PaperEnv::Tgv => 8_000,
        PaperEnv::Abc => 3_000,
        PaperEnv::Turb => 2_000,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn try_spec(algo: Algo, env: EnvName, overrides: &[(&str, &str)]) -> Result<TrainSpec, SpecError> {
        TrainSpec::new(algo, env, 3, Some(10)).with_overrides(overrides.iter().copied())
    }

    fn spec(algo: Algo, env: EnvName, overrides: &[(&str, &str)]) -> TrainSpec {
        try_spec(algo, env, overrides).unwrap()
    }

    #[test]
    fn every_preset_resolves_to_a_resolution_that_reads_back_as_itself() {
        let mut resolved = 0;
        for algo in Algo::ALL {
            for env in EnvName::ALL {
                for variant in Variant::ALL {
                    for episodes in [None, Some(1_000_000)] {
                        let s = TrainSpec { variant, ..TrainSpec::new(algo, env, 7, episodes) };
                        let Ok(r) = s.resolve() else { continue };
                        let json = serde_json::to_string(&r.resolution()).unwrap();
                        let back: Resolution = serde_json::from_str(&json).unwrap();
                        assert_eq!(s.with_resolution(back), Ok(r.clone()), "{algo} {env} {variant}");
                        resolved += 1;
                    }
                }
            }
        }
        // Every learner in every environment by the paper's presets, at
        // least (the authors' variant exists for some cells only).
        assert!(resolved >= 2 * Algo::ALL.len() * EnvName::ALL.len(), "{resolved}");
    }

    #[test]
    fn a_stored_resolution_runs_as_stored_and_is_checked_as_a_whole() {
        let s = TrainSpec::new(Algo::Ppo, EnvName::Tgv, 0, Some(1000));
        let r = s.resolve().unwrap().resolution();
        // A value the presets would not give is what runs: the spec is not resolved again.
        let mut other = r.clone();
        let AlgoConfig::Ppo(c) = &mut other.algo else { unreachable!() };
        c.gamma = 0.5;
        let run = s.with_resolution(other.clone()).unwrap();
        assert!(matches!(&run.algo, AlgoConfig::Ppo(c) if c.gamma == 0.5));
        // Out of a key's bound, named as an override of it would be.
        let AlgoConfig::Ppo(c) = &mut other.algo else { unreachable!() };
        c.actor_lr = -1.0;
        let e = s.with_resolution(other).unwrap_err().0;
        assert!(e.contains("actor_lr") && e.contains("-1"), "{e}");
        // An environment out of its limits.
        let mut env = r.clone();
        env.env.speed = f64::NAN;
        assert!(s.with_resolution(env).unwrap_err().0.contains('v'));
        // Another cell's, budget's or rule's resolution does not apply.
        let abc = TrainSpec::new(Algo::Ppo, EnvName::Abc, 0, Some(1000)).resolve().unwrap().resolution();
        assert!(s.with_resolution(abc).unwrap_err().0.contains("does not apply"));
        let ql = TrainSpec::new(Algo::Ql, EnvName::Tgv, 0, Some(1000)).resolve().unwrap().resolution();
        assert!(s.with_resolution(ql).unwrap_err().0.contains("does not apply"));
        assert!(s.with_resolution(Resolution { budget: 999, ..r.clone() }).unwrap_err().0.contains("budget"));
        let ruled = TrainSpec { best: Some(BestRule::Final), ..s.clone() };
        assert!(ruled.with_resolution(r.clone()).unwrap_err().0.contains("rule"));
        // A combination single bounds allow but the learner does not.
        let mut combo = r;
        let AlgoConfig::Ppo(c) = &mut combo.algo else { unreachable!() };
        c.minibatches = c.n_envs * c.rollout + 1;
        assert!(s.with_resolution(combo).unwrap_err().0.contains("minibatches"));
    }

    #[test]
    fn bad_specs_are_refused_with_what_is_allowed() {
        let check = |s: Result<TrainSpec, SpecError>, want: &[&str]| {
            let e = s.and_then(|s| s.resolve()).unwrap_err().to_string();
            for w in want {
                assert!(e.contains(w), "{e:?} should mention {w:?}");
            }
        };
        let tgv = EnvName::Tgv;
        check(try_spec(Algo::Ppo, tgv, &[("clipp", "0.2")]), &["\"clipp\"", "clip", "gae_lambda", "decision_interval"]);
        check(try_spec(Algo::Ppo, tgv, &[("clip", "-1")]), &["\"-1\"", "clip", "expected"]);
        check(try_spec(Algo::Ppo, tgv, &[("gamma", "1.5")]), &["\"1.5\"", "[0, 1]"]);
        check(try_spec(Algo::Ql, tgv, &[("v", "fast")]), &["\"fast\"", "v"]);
        check(try_spec(Algo::A2c, tgv, &[("split", "test")]), &["split"]);
        check(Ok(TrainSpec::new(Algo::Ppo, tgv, 0, Some(0))), &["0", "expected"]);
        check(Ok(TrainSpec::new(Algo::Ppo, tgv, 0, Some(MAX_EPISODES + 1))), &["1000000001", "expected"]);
        check(Ok(TrainSpec::new(Algo::Ppo, tgv, u64::MAX, None)), &["seed", "expected"]);
        check(try_spec(Algo::Ppo, tgv, &[("minibatches", "2000")]), &["minibatches", "2000"]);
        let mut authors = spec(Algo::Ppo, tgv, &[]);
        authors.variant = Variant::Authors;
        check(Ok(authors), &["authors", "ppo TGV", "ppo TURB"]);
        spec(Algo::Ppo, tgv, &[("clip", "0.2"), ("decision_interval", "0.5"), ("head", "natural")]).resolve().unwrap();
        TrainSpec::new(Algo::Ppo, tgv, 0, None).resolve().unwrap();
    }

    #[test]
    fn overrides_apply_in_order_after_the_variant() {
        let r = spec(Algo::Ppo, EnvName::Tgv, &[("gamma", "0.9"), ("gamma", "0.95"), ("decisions", "20")])
            .resolve()
            .unwrap();
        let AlgoConfig::Ppo(p) = &r.algo else { unreachable!() };
        assert_eq!((p.gamma, r.env.decisions, r.env.split), (0.95, 20, Split::Train));
        assert_eq!((r.budget, r.best), (10, BestRule::CurvePeak));

        let mut s = TrainSpec::new(Algo::Ppo, EnvName::Turb, 0, None);
        s.variant = Variant::Authors;
        let r = s.resolve().unwrap();
        let AlgoConfig::Ppo(p) = &r.algo else { unreachable!() };
        assert_eq!((p.n_envs, p.rollout, p.gamma, r.best), (1000, 100, 0.999, BestRule::Final));
        // An explicit rule beats the variant's, and a user's override beats the variant's.
        s.best = Some(BestRule::CurvePeak);
        s = s.with_overrides([("gamma", "0.99")]).unwrap();
        let r = s.resolve().unwrap();
        let AlgoConfig::Ppo(p) = &r.algo else { unreachable!() };
        assert_eq!((p.gamma, r.best), (0.99, BestRule::CurvePeak));

        let mut a = TrainSpec::new(Algo::A2c, EnvName::Turb, 0, None);
        a.variant = Variant::Authors;
        let r = a.resolve().unwrap();
        assert_eq!((r.env.substeps(), r.env.decisions), (10, 50));
        assert!((r.env.episode_time() - 5.0).abs() < 1e-12);
    }

    #[test]
    fn best_rules_parse_and_print_back() {
        for s in ["curve_peak", "final", "eval_peak:10000:500", "eval_peak:7:3"] {
            assert_eq!(s.parse::<BestRule>().unwrap().to_string(), s);
        }
        assert_eq!("eval".parse::<BestRule>().unwrap(), BestRule::EvalPeak { every: 10_000, episodes: 500 });
        for bad in ["best", "eval_peak:0", "eval_peak:10:0", "eval_peak:x", "final:3", "eval_peak:1:2:3"] {
            let e = bad.parse::<BestRule>().unwrap_err().to_string();
            assert!(e.contains("expected"), "{bad}: {e}");
        }
        let json = serde_json::to_string(&BestRule::EvalPeak { every: 5, episodes: 6 }).unwrap();
        assert_eq!(json, r#"{"rule":"eval_peak","every":5,"episodes":6}"#);
    }

    #[test]
    fn specs_stored_before_variants_existed_still_read() {
        let old = r#"{"algo":"ppo","env":"TGV","seed":1,"episodes":null,"overrides":[["clip","0.2"]]}"#;
        let s: TrainSpec = serde_json::from_str(old).unwrap();
        assert_eq!((s.variant, s.best), (Variant::Paper, None));
    }

    #[test]
    fn options_are_bounded() {
        TrainOptions::default().validate().unwrap();
        let e = TrainOptions { curve_every: 0, ..TrainOptions::default() }.validate().unwrap_err().to_string();
        assert!(e.contains("curve_every 0") && e.contains("expected"), "{e}");
        let e = TrainOptions { eval_episodes: MAX_EVAL_EPISODES + 1, ..TrainOptions::default() }
            .validate()
            .unwrap_err()
            .to_string();
        assert!(e.contains("eval_episodes"), "{e}");
    }
}
