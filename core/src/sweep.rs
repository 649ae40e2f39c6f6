//! Hyperparameter sweeps: one experiment over several configurations.
//!
//! A [`Sweep`] names parameters (any key a `KEY=VALUE` override accepts) and
//! what each may take: a list of values, or a range (uniform or log-uniform).
//! [`Sweep::configurations`] expands it, once, into the configurations'
//! overrides:
//! - a **grid** (no `sample`): the Cartesian product of the value lists, the
//!   first parameter varying slowest;
//! - a **random search** (`sample = K`): K configurations, configuration `i`
//!   drawn from its own stream `rng::stream(seed, SWEEP + i)` — each list
//!   parameter a uniform choice, each range a uniform or log-uniform draw
//!   rounded to 4 significant digits — so the same spec and seed give the
//!   same configurations, and `sample = 8` is a prefix of `sample = 16`.
//!
//! The draws use the generator's raw 64-bit output (not `rand`'s float
//! sampler), so configurations do not change when a dependency is upgraded.
//! Whether each configuration is a valid run is checked where runs are
//! checked, [`crate::spec::TrainSpec::resolve`]; sizes are bounded here by
//! [`crate::spec::MAX_SWEEP_CONFIGS`].

use std::fmt;
use std::str::FromStr;

use rand::RngCore as _;

use crate::rng;
use crate::spec::{BestRule, SpecError, MAX_SWEEP_CONFIGS, MAX_SWEEP_PARAMS};

/// A numeric range of a random search.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Range {
    /// Lowest value (for `log`, above 0).
    pub lo: f64,
    /// Highest value, above `lo`.
    pub hi: f64,
    /// Log-uniform rather than uniform.
    #[serde(default)]
    pub log: bool,
    /// Draw whole numbers (for integer keys such as `n_envs`; both bounds
    /// must then be whole).
    #[serde(default)]
    pub integer: bool,
}

impl Range {
    fn check(&self, key: &str) -> Result<(), SpecError> {
        let (lo, hi) = (self.lo, self.hi);
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(SpecError(format!(
                "sweep range of {key} from {lo} to {hi} is empty (expected finite bounds with lo < hi)"
            )));
        }
        if self.log && lo <= 0.0 {
            return Err(SpecError(format!("log sweep range of {key} starts at {lo} (expected lo > 0)")));
        }
        if self.integer && (lo.fract() != 0.0 || hi.fract() != 0.0) {
            return Err(SpecError(format!("integer sweep range of {key} from {lo} to {hi} (expected whole bounds)")));
        }
        Ok(())
    }

    /// The value at `u ∈ [0, 1)`, as an override value.
    fn at(&self, u: f64) -> String {
        // Whole numbers: draw in [lo, hi + 1) and round down, so that each of
        // lo..=hi gets its share (on the log scale for `log`).
        let hi = if self.integer { self.hi + 1.0 } else { self.hi };
        let x =
            if self.log { (self.lo.ln() + u * (hi.ln() - self.lo.ln())).exp() } else { self.lo + u * (hi - self.lo) };
        if self.integer {
            let n = x.floor().clamp(self.lo, self.hi);
            return format!("{n}");
        }
        let rounded: f64 = format!("{x:.3e}").parse().expect("a formatted float parses");
        format!("{}", rounded.clamp(self.lo, self.hi))
    }
}

/// What one swept parameter may take.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Domain {
    /// These override values: a grid axis, or a uniform choice in a random search.
    Values(Vec<String>),
    /// A range (random search only).
    Range(Range),
}

/// One swept parameter.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SweepParam {
    pub key: String,
    pub domain: Domain,
}

impl FromStr for SweepParam {
    type Err = SpecError;
    /// `KEY=V1,V2,…` (values), `KEY=LO..HI` (uniform) or `KEY=log:LO..HI`
    /// (log-uniform); a range with whole bounds (`n_envs=100..400`) draws
    /// whole numbers.
    fn from_str(s: &str) -> Result<Self, SpecError> {
        let bad = |why: &str| {
            SpecError(format!(
                "sweep {s:?} {why} (expected KEY=V1,V2,…, KEY=LO..HI or KEY=log:LO..HI, e.g. actor_lr=log:1e-5..1e-3)"
            ))
        };
        let (key, spec) = s.split_once('=').ok_or_else(|| bad("is not KEY=VALUES"))?;
        let key = key.trim().to_string();
        if key.is_empty() {
            return Err(bad("has an empty key"));
        }
        let spec = spec.trim();
        let (log, body) = match spec.strip_prefix("log:") {
            Some(rest) => (true, rest),
            None => (false, spec),
        };
        let domain = match body.split_once("..") {
            Some((lo, hi)) => {
                let num = |t: &str| {
                    t.trim().parse::<f64>().map_err(|_| bad(&format!("has a bound {t:?} that is not a number")))
                };
                let whole = |t: &str| t.trim().parse::<i64>().is_ok();
                Domain::Range(Range { lo: num(lo)?, hi: num(hi)?, log, integer: whole(lo) && whole(hi) })
            }
            None if log => return Err(bad("has log: without a range LO..HI")),
            None => {
                let values: Vec<String> = body.split(',').map(|v| v.trim().to_string()).collect();
                if values.iter().any(|v| v.is_empty()) {
                    return Err(bad("has an empty value"));
                }
                Domain::Values(values)
            }
        };
        Ok(SweepParam { key, domain })
    }
}

impl fmt::Display for SweepParam {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.domain {
            Domain::Values(v) => write!(f, "{}={}", self.key, v.join(",")),
            Domain::Range(r) => write!(f, "{}={}{}..{}", self.key, if r.log { "log:" } else { "" }, r.lo, r.hi),
        }
    }
}

/// What a rung ranks the configurations by.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RungScore {
    /// The learning curve: each seed's first curve point (the 1000-episode
    /// moving average of the stochastic training score) at or past the rung.
    #[default]
    Curve,
    /// The deterministic evaluation of the best-agent rule `eval_peak`: each
    /// seed's first evaluation (on the rule's training-split episodes) at or
    /// past the rung. It needs that rule, with a period dividing every rung.
    Eval,
}

impl RungScore {
    /// The name in requests, in stored decisions and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            RungScore::Curve => "curve",
            RungScore::Eval => "eval",
        }
    }
}

impl fmt::Display for RungScore {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for RungScore {
    type Err = SpecError;
    fn from_str(s: &str) -> Result<Self, SpecError> {
        match s.trim().to_ascii_lowercase().as_str() {
            "curve" => Ok(RungScore::Curve),
            "eval" => Ok(RungScore::Eval),
            _ => Err(SpecError(format!("unknown rung score {s:?} (expected curve or eval)"))),
        }
    }
}

/// Early stopping of a sweep's weak configurations: synchronous successive
/// halving over the learning curves.
///
/// At rung `k` (after `rungs[k]` training episodes) every job of every
/// configuration still in the race waits (paused at a checkpoint, or
/// finished); each configuration is then scored by the mean over its seeds
/// of their first [`RungScore`] at or after `rungs[k]` episodes — a curve
/// point, or a deterministic evaluation (seed order; a seed without one does
/// not count, a configuration without any scores −∞) — and the best
/// `⌈n / eta⌉` of the `n` go on (ties to the lower index); the jobs of the
/// others are stopped (cancelled, their curves kept). The decision is a
/// function of the curves alone, which depend on the seeds alone: the same
/// sweep stops the same configurations.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EarlyStop {
    /// Episode counts of the rungs, increasing, each below the budget.
    pub rungs: Vec<u64>,
    /// Keep the best `⌈n / eta⌉` configurations at each rung.
    pub eta: u32,
    /// What a rung ranks by (default: the curve).
    #[serde(default)]
    pub score: RungScore,
}

impl EarlyStop {
    /// Most rungs of one sweep.
    pub const MAX_RUNGS: usize = 8;
    /// Largest `eta`.
    pub const MAX_ETA: u32 = 16;

    /// Check the rungs against the budget of each job and, for
    /// [`RungScore::Eval`], against the runs' best-agent rule `best`.
    pub fn check(&self, budget: u64, best: BestRule) -> Result<(), SpecError> {
        if self.rungs.is_empty() || self.rungs.len() > Self::MAX_RUNGS {
            return Err(SpecError(format!(
                "early stopping has {} rungs (expected 1 to {})",
                self.rungs.len(),
                Self::MAX_RUNGS
            )));
        }
        for (i, &r) in self.rungs.iter().enumerate() {
            if !(1..budget).contains(&r) || (i > 0 && r <= self.rungs[i - 1]) {
                return Err(SpecError(format!(
                    "early-stopping rung {r} is not allowed (expected increasing episode counts in [1, {}], below the budget)",
                    budget.saturating_sub(1)
                )));
            }
        }
        if !(2..=Self::MAX_ETA).contains(&self.eta) {
            return Err(SpecError(format!(
                "early-stopping eta = {} is not allowed (expected 2 to {}: keep the best 1/eta at each rung)",
                self.eta,
                Self::MAX_ETA
            )));
        }
        if self.score == RungScore::Eval {
            let rungs: Vec<String> = self.rungs.iter().map(u64::to_string).collect();
            match best {
                BestRule::EvalPeak { every, .. } => {
                    if let Some(r) = self.rungs.iter().find(|&&r| r % every != 0) {
                        return Err(SpecError(format!(
                            "early stopping by eval at rung {r}: the eval_peak period {every} does not divide it (expected a period dividing every rung, {})",
                            rungs.join(", ")
                        )));
                    }
                }
                other => {
                    return Err(SpecError(format!(
                        "early stopping by eval needs the best-agent rule eval_peak:EVERY:EPISODES, not {other} (expected EVERY dividing every rung, {}; or rung score curve)",
                        rungs.join(", ")
                    )))
                }
            }
        }
        Ok(())
    }

    /// The configurations that go on from a rung, best first: `scores`
    /// holds `(configuration, score)` of those still in the race.
    pub fn survivors(&self, scores: &[(usize, f64)]) -> Vec<usize> {
        let mut ranked = scores.to_vec();
        ranked.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        let keep = scores.len().div_ceil(self.eta as usize).max(1);
        ranked.into_iter().take(keep).map(|(c, _)| c).collect()
    }
}

/// A sweep: its parameters, and for a random search the number of
/// configurations to draw and the seed they are drawn from.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sweep {
    pub params: Vec<SweepParam>,
    /// Random search: draw this many configurations (`None`: the grid).
    #[serde(default)]
    pub sample: Option<u32>,
    /// Seed of a random search's draws.
    #[serde(default)]
    pub seed: u64,
    /// Stop weak configurations early (`None`: run them all to the end).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub early_stop: Option<EarlyStop>,
}

impl Sweep {
    /// Every configuration's `(key, value)` overrides, in order; each one
    /// lists the parameters in the sweep's order.
    pub fn configurations(&self) -> Result<Vec<Vec<(String, String)>>, SpecError> {
        if self.params.is_empty() {
            return Err("a sweep needs at least one parameter".into());
        }
        if self.params.len() > MAX_SWEEP_PARAMS {
            return Err(SpecError(format!(
                "{} sweep parameters is too many (at most {MAX_SWEEP_PARAMS})",
                self.params.len()
            )));
        }
        for (i, p) in self.params.iter().enumerate() {
            if p.key.trim().is_empty() {
                return Err(SpecError(format!("sweep parameter {i} has an empty key")));
            }
            if self.params[..i].iter().any(|q| q.key == p.key) {
                return Err(SpecError(format!("sweep parameter {} is given twice", p.key)));
            }
            match &p.domain {
                Domain::Values(v) if v.is_empty() => {
                    return Err(SpecError(format!("sweep parameter {} has no values", p.key)))
                }
                Domain::Values(v) => {
                    if let Some(d) = v.iter().enumerate().find_map(|(j, x)| v[..j].contains(x).then_some(x)) {
                        return Err(SpecError(format!("sweep parameter {} lists {d} twice", p.key)));
                    }
                }
                Domain::Range(r) => r.check(&p.key)?,
            }
        }
        match self.sample {
            None => self.grid(),
            Some(k) => {
                if !(1..=MAX_SWEEP_CONFIGS as u32).contains(&k) {
                    return Err(SpecError(format!(
                        "sample = {k} is not allowed (expected 1 to {MAX_SWEEP_CONFIGS} configurations)"
                    )));
                }
                Ok((0..k as u64).map(|i| self.draw(i)).collect())
            }
        }
    }

    fn grid(&self) -> Result<Vec<Vec<(String, String)>>, SpecError> {
        let mut axes = Vec::with_capacity(self.params.len());
        for p in &self.params {
            match &p.domain {
                Domain::Values(v) => axes.push((p.key.as_str(), v)),
                Domain::Range(_) => {
                    return Err(SpecError(format!(
                        "sweep parameter {p} is a range: a range needs a random search (sample = K configurations)"
                    )))
                }
            }
        }
        let size = axes.iter().try_fold(1usize, |n, (_, v)| n.checked_mul(v.len())).unwrap_or(usize::MAX);
        if size > MAX_SWEEP_CONFIGS {
            let dims: Vec<String> = axes.iter().map(|(_, v)| v.len().to_string()).collect();
            return Err(SpecError(format!(
                "a grid of {} = {size} configurations is too large (at most {MAX_SWEEP_CONFIGS}; use fewer values or a random search)",
                dims.join(" × ")
            )));
        }
        let mut out = vec![Vec::new()];
        for (key, values) in axes {
            out = out
                .into_iter()
                .flat_map(|c| {
                    values.iter().map(move |v| {
                        let mut c = c.clone();
                        c.push((key.to_string(), v.clone()));
                        c
                    })
                })
                .collect();
        }
        Ok(out)
    }

    /// Configuration `i` of a random search.
    fn draw(&self, i: u64) -> Vec<(String, String)> {
        let mut r = rng::stream(self.seed, rng::purpose::SWEEP + i);
        self.params
            .iter()
            .map(|p| {
                let value = match &p.domain {
                    // The high half of a 128-bit product: an index in [0, n).
                    Domain::Values(v) => v[((r.next_u64() as u128 * v.len() as u128) >> 64) as usize].clone(),
                    Domain::Range(range) => range.at((r.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)),
                };
                (p.key.clone(), value)
            })
            .collect()
    }
}

/// `k=v, k=v`: a configuration as people read it.
pub fn describe(config: &[(String, String)]) -> String {
    config.iter().map(|(k, v)| format!("{k}={v}")).collect::<Vec<_>>().join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sweep(params: &[&str], sample: Option<u32>, seed: u64) -> Sweep {
        Sweep { params: params.iter().map(|p| p.parse().unwrap()).collect(), sample, seed, early_stop: None }
    }

    #[test]
    fn successive_halving_keeps_the_best_fraction_ties_to_the_lower_index() {
        let es = EarlyStop { rungs: vec![100, 300], eta: 3, score: RungScore::Curve };
        es.check(1000, BestRule::CurvePeak).unwrap();
        let scores = [(0, 1.0), (1, 1.5), (2, f64::NEG_INFINITY), (3, 1.5), (4, 0.2), (5, 1.2), (6, 0.9)];
        assert_eq!(es.survivors(&scores), [1, 3, 5]);
        assert_eq!(es.survivors(&scores[..2]), [1]);
        assert_eq!(EarlyStop { eta: 2, ..es.clone() }.survivors(&scores), [1, 3, 5, 0]);
        for (bad, budget, want) in [
            (EarlyStop { rungs: vec![], eta: 2, score: RungScore::Curve }, 1000, "0 rungs"),
            (EarlyStop { rungs: vec![300, 200], eta: 2, score: RungScore::Curve }, 1000, "rung 200"),
            (EarlyStop { rungs: vec![1000], eta: 2, score: RungScore::Curve }, 1000, "rung 1000"),
            (EarlyStop { rungs: vec![100], eta: 1, score: RungScore::Curve }, 1000, "eta = 1"),
        ] {
            let e = bad.check(budget, BestRule::CurvePeak).unwrap_err().to_string();
            assert!(e.contains(want) && e.contains("expected"), "{e}");
        }
    }

    #[test]
    fn ranking_by_eval_needs_eval_peak_with_a_period_dividing_every_rung() {
        let es = EarlyStop { rungs: vec![2000, 4000], eta: 3, score: RungScore::Eval };
        let eval = |every| BestRule::EvalPeak { every, episodes: 100 };
        for every in [1, 500, 1000, 2000] {
            es.check(8000, eval(every)).unwrap();
        }
        for (best, want) in [
            (BestRule::CurvePeak, "not curve_peak"),
            (BestRule::Final, "not final"),
            (eval(3000), "rung 2000: the eval_peak period 3000"),
            (eval(4000), "rung 2000: the eval_peak period 4000"),
            (eval(1500), "rung 2000: the eval_peak period 1500"),
        ] {
            let e = es.check(8000, best).unwrap_err().to_string();
            assert!(e.contains(want) && e.contains("expected") && e.contains("2000, 4000"), "{best}: {e}");
        }
        // The rung checks come first; ranking by the curve takes any rule.
        let e = EarlyStop { rungs: vec![9000], ..es.clone() }.check(8000, eval(1000)).unwrap_err().to_string();
        assert!(e.contains("rung 9000"), "{e}");
        EarlyStop { score: RungScore::Curve, ..es.clone() }.check(8000, BestRule::Final).unwrap();
        // The names, and a stored rule without a score reads as the curve.
        for r in [RungScore::Curve, RungScore::Eval] {
            assert_eq!(r.name().parse::<RungScore>().unwrap(), r);
            assert_eq!(serde_json::to_string(&r).unwrap(), format!("{:?}", r.name()));
        }
        let e = "best".parse::<RungScore>().unwrap_err().to_string();
        assert!(e.contains("\"best\"") && e.contains("expected curve or eval"), "{e}");
        let old: EarlyStop = serde_json::from_str(r#"{"rungs":[100],"eta":2}"#).unwrap();
        assert_eq!(old.score, RungScore::Curve);
    }

    fn err(s: Sweep) -> String {
        s.configurations().unwrap_err().to_string()
    }

    #[test]
    fn a_grid_is_the_product_first_parameter_slowest() {
        let c = sweep(&["actor_lr=1e-4,3e-4,1e-3", "clip=0.1,0.2"], None, 0).configurations().unwrap();
        assert_eq!(c.len(), 6);
        assert_eq!(describe(&c[0]), "actor_lr=1e-4, clip=0.1");
        assert_eq!(describe(&c[1]), "actor_lr=1e-4, clip=0.2");
        assert_eq!(describe(&c[5]), "actor_lr=1e-3, clip=0.2");
    }

    #[test]
    fn specs_parse_and_print_back() {
        for s in ["gamma=0.9,0.99", "actor_lr=log:0.00001..0.001", "gamma=0.95..0.999"] {
            assert_eq!(s.parse::<SweepParam>().unwrap().to_string(), s);
        }
        let p: SweepParam = "n_envs=100..400".parse().unwrap();
        assert!(matches!(p.domain, Domain::Range(Range { integer: true, log: false, .. })));
        for (bad, want) in [
            ("gamma", "KEY=VALUES"),
            ("=1,2", "empty key"),
            ("gamma=0.9,,0.99", "empty value"),
            ("gamma=log:0.9", "log: without a range"),
            ("gamma=a..b", "\"a\""),
        ] {
            let e = bad.parse::<SweepParam>().unwrap_err().to_string();
            assert!(e.contains(want) && e.contains("expected KEY="), "{bad}: {e}");
        }
    }

    #[test]
    fn bad_sweeps_are_named() {
        assert!(err(sweep(&[], None, 0)).contains("at least one parameter"));
        assert!(err(sweep(&["gamma=0.9", "gamma=0.99"], None, 0)).contains("gamma is given twice"));
        assert!(err(sweep(&["gamma=0.9,0.9"], None, 0)).contains("lists 0.9 twice"));
        assert!(err(sweep(&["gamma=0.9..0.99"], None, 0)).contains("needs a random search"));
        assert!(err(sweep(&["gamma=0.99..0.9"], Some(3), 0)).contains("is empty"));
        assert!(err(sweep(&["actor_lr=log:0..1"], Some(3), 0)).contains("expected lo > 0"));
        assert!(err(sweep(&["gamma=0.9..0.99"], Some(0), 0)).contains("sample = 0"));
        let values: Vec<String> = (0..20).map(|i| i.to_string()).collect();
        let big = format!("a={}", values.join(","));
        let e = err(sweep(&[&big, &big.replace("a=", "b=")], None, 0));
        assert!(e.contains("20 × 20 = 400 configurations is too large") && e.contains("at most 256"), "{e}");
    }

    #[test]
    fn random_search_is_reproducible_in_range_and_prefix_stable() {
        let s =
            sweep(&["actor_lr=log:1e-5..1e-3", "gamma=0.95..0.999", "clip=0.1,0.2,0.3", "n_envs=10..20"], Some(200), 7);
        let a = s.configurations().unwrap();
        assert_eq!(a, s.configurations().unwrap());
        let eight = Sweep { sample: Some(8), ..s.clone() }.configurations().unwrap();
        assert_eq!(&a[..8], &eight[..]);
        assert_ne!(a, Sweep { seed: 8, ..s.clone() }.configurations().unwrap());
        let num = |c: &[(String, String)], i: usize| c[i].1.parse::<f64>().unwrap();
        let mut logs = Vec::new();
        for c in &a {
            let lr = num(c, 0);
            assert!((1e-5..=1e-3).contains(&lr), "{lr}");
            assert!((0.95..=0.999).contains(&num(c, 1)));
            assert!(["0.1", "0.2", "0.3"].contains(&c[2].1.as_str()));
            let n: i64 = c[3].1.parse().unwrap();
            assert!((10..=20).contains(&n));
            logs.push(lr.log10());
        }
        // Log-uniform on [1e-5, 1e-3]: log10 is uniform on [-5, -3], mean -4, sd 2/√12.
        let mean = logs.iter().sum::<f64>() / logs.len() as f64;
        let sd = 2.0 / 12f64.sqrt() / (logs.len() as f64).sqrt();
        assert!((mean + 4.0).abs() < 4.0 * sd, "mean of log10 lr = {mean}");
        // Every choice and every whole number appears.
        for v in ["0.1", "0.2", "0.3"] {
            assert!(a.iter().any(|c| c[2].1 == v), "{v}");
        }
        for n in 10..=20 {
            assert!(a.iter().any(|c| c[3].1 == n.to_string()), "{n}");
        }
    }
}
