//! Environments: a flow plus the agent's parameters (the presets of docs/science.md §2).
//!
//! An [`EnvConfig`] is plain data (speed, time step, decision interval, episode
//! length, observable, start times); every field can be overridden by name
//! with [`EnvConfig::set`]. An [`Environment`] joins a validated config to its
//! flow; [`crate::vecenv`] makes batched simulators from it.

use std::fmt;
use std::path::Path;
use std::str::FromStr;

use crate::flow::{Abc, Flow, Tgv, Turb2dFlow, Turb3dFlow, TurbFlow};
use crate::params::{Bound, SetError};
pub use crate::preset::{EnvFlow, Observable, PaperEnv, Preset, PresetError, Split, StartTimes};

/// Errors in environment names, parameters and overrides.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EnvError {
    #[error("unknown env {0:?} (expected {list})", list = EnvName::expected())]
    UnknownEnv(String),
    #[error("unknown env parameter {0:?} (expected one of: {1})")]
    UnknownKey(String, &'static str),
    #[error("invalid value {value:?} for {key}: {why}")]
    BadValue { key: String, value: String, why: String },
    #[error(transparent)]
    Param(crate::params::SetError),
    #[error(transparent)]
    Name(#[from] PresetError),
    #[error("observable {observable} does not exist in {dim}D")]
    ObservableDim { observable: Observable, dim: usize },
    #[error("the {0} flow is not available: {1}")]
    FlowUnavailable(EnvName, String),
}

impl From<SetError> for EnvError {
    fn from(e: SetError) -> Self {
        match e {
            SetError::UnknownKey(k) => EnvError::UnknownKey(k, ENV_KEYS),
            e => EnvError::Param(e),
        }
    }
}

/// Something to do with an environment's flow whatever its type and
/// dimension ([`FlowKind::visit`]): make a batch of agents over it, sample
/// it for a picture.
pub trait FlowVisitor {
    type Out;
    fn visit<const D: usize, F: Flow<D> + EnvFlow<D>>(self, flow: &F) -> Self::Out;
}

/// The registry: every environment as one line, `Variant = "NAME", flow
/// type, dimension`. It makes [`EnvName`] (with its name, dimension, τ* and
/// preset), [`FlowKind`] and [`FlowKind::visit`]; the flow type implements
/// [`Flow`] and [`EnvFlow`] in its module of [`crate::flow`].
macro_rules! environments {
    ($($variant:ident = $name:literal, $flow:ty, $dim:literal;)*) => {
        /// An environment's name: the paper's three (TGV, ABC, TURB), then the others.
        #[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
        #[serde(rename_all = "UPPERCASE")]
        pub enum EnvName {
            $($variant,)*
        }

        impl EnvName {
            /// Every environment, in registry order.
            pub const ALL: [EnvName; [$($name),*].len()] = [$(EnvName::$variant),*];

            pub fn as_str(self) -> &'static str {
                match self {
                    $(EnvName::$variant => $name,)*
                }
            }

            /// Spatial dimension: the agent's position and its swimming direction.
            pub fn dim(self) -> usize {
                match self {
                    $(EnvName::$variant => $dim,)*
                }
            }

            /// The surfing baseline's τ* ([`EnvFlow::TAU_STAR`]).
            pub fn tau_star(self) -> f64 {
                match self {
                    $(EnvName::$variant => <$flow as EnvFlow<$dim>>::TAU_STAR,)*
                }
            }

            /// The paper environment whose learner hyperparameters this one takes.
            pub fn learners(self) -> PaperEnv {
                match self {
                    $(EnvName::$variant => <$flow as EnvFlow<$dim>>::LEARNERS,)*
                }
            }

            /// One line about the flow ([`EnvFlow::ABOUT`]).
            pub fn about(self) -> &'static str {
                match self {
                    $(EnvName::$variant => <$flow as EnvFlow<$dim>>::ABOUT,)*
                }
            }

            fn preset_parts(self) -> Preset {
                match self {
                    $(EnvName::$variant => <$flow as EnvFlow<$dim>>::PRESET,)*
                }
            }

            fn starts(self, split: Split) -> StartTimes {
                match self {
                    $(EnvName::$variant => <$flow as EnvFlow<$dim>>::starts(split),)*
                }
            }

            fn analytic_flow(self) -> Option<FlowKind> {
                match self {
                    $(EnvName::$variant => <$flow as EnvFlow<$dim>>::analytic().map(FlowKind::$variant),)*
                }
            }
        }

        impl FromStr for EnvName {
            type Err = EnvError;
            fn from_str(s: &str) -> Result<Self, EnvError> {
                EnvName::ALL
                    .into_iter()
                    .find(|e| e.as_str().eq_ignore_ascii_case(s))
                    .ok_or_else(|| EnvError::UnknownEnv(s.to_string()))
            }
        }

        /// The flow behind an environment (TURB's is cheap to clone: it
        /// shares one mmap of its record).
        #[derive(Debug, Clone)]
        pub enum FlowKind {
            $($variant($flow),)*
        }

        impl FlowKind {
            /// Run `v` on the flow, with its type and dimension known.
            pub fn visit<V: FlowVisitor>(&self, v: V) -> V::Out {
                match self {
                    $(FlowKind::$variant(f) => v.visit::<$dim, $flow>(f),)*
                }
            }
        }
    };
}

environments! {
    Tgv = "TGV", Tgv, 2;
    Abc = "ABC", Abc, 3;
    Turb = "TURB", TurbFlow, 2;
    Otgv = "OTGV", crate::flow::otgv::OscillatingTgv, 2;
    Turb3d = "TURB3D", Turb3dFlow, 3;
    Turb2d = "TURB2D", Turb2dFlow, 2;
}

impl PaperEnv {
    pub const fn env(self) -> EnvName {
        match self {
            PaperEnv::Tgv => EnvName::Tgv,
            PaperEnv::Abc => EnvName::Abc,
            PaperEnv::Turb => EnvName::Turb,
        }
    }
}

impl EnvName {
    /// The environments of the paper's Table 3.
    pub const PAPER: [EnvName; 3] = [PaperEnv::Tgv.env(), PaperEnv::Abc.env(), PaperEnv::Turb.env()];

    /// Whether this is one of the paper's environments.
    pub fn is_paper(self) -> bool {
        Self::PAPER.contains(&self)
    }

    /// Whether its flow is read from a record on disk (made once, by
    /// `rlflow-cli flow generate` or on first use) rather than computed.
    pub fn is_recorded(self) -> bool {
        self.analytic_flow().is_none()
    }

    /// The names, as an error message lists them ("TGV, ABC or TURB").
    pub fn expected() -> String {
        let names: Vec<&str> = Self::ALL.iter().map(|e| e.as_str()).collect();
        match names.split_last() {
            Some((last, rest)) if !rest.is_empty() => format!("{} or {last}", rest.join(", ")),
            _ => names.concat(),
        }
    }
}

impl fmt::Display for EnvName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Everything that defines an environment except the flow's data.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnvConfig {
    pub name: EnvName,
    /// Swimming speed `v`.
    pub speed: f64,
    /// RK4 time step. Default 0.01 in every env (docs/science.md §2).
    pub dt: f64,
    /// Time between two decisions: a positive multiple of `dt`.
    pub decision_interval: f64,
    /// Decisions per episode; the episode lasts `T = decisions × decision_interval`.
    pub decisions: usize,
    pub observable: Observable,
    /// For an unsteady flow: which part of the record episodes start in.
    pub split: Split,
    pub start: StartTimes,
}

/// Largest swimming speed: 400 times the paper's TGV speed; beyond it the
/// flow no longer matters and positions lose their precision.
pub const MAX_SPEED: f64 = 100.0;
/// Smallest speed a scored run may have: the score `Z/(vT)` divides by `v`.
pub const MIN_SCORED_SPEED: f64 = 1e-3;
/// Bounds of the RK4 time step (the paper's is 0.01).
pub const MIN_DT: f64 = 1e-6;
pub const MAX_DT: f64 = 1.0;
/// Longest decision interval (the paper's longest is 1, in TGV).
pub const MAX_DECISION_INTERVAL: f64 = 100.0;
/// Most decisions in an episode (the paper's most is 500, in TURB).
pub const MAX_DECISIONS: usize = 1_000_000;
/// Most RK4 steps in one episode (`decisions × substeps`; the paper's most is
/// 4000, in TGV): bounds the time an episode takes.
pub const MAX_EPISODE_STEPS: u64 = 10_000_000;

/// Keys accepted by [`EnvConfig::set`] (those of [`EnvOverrides`]).
pub const ENV_KEYS: &str = "v, dt, decision_interval, decisions, observable, split";

crate::partial_config! {
    /// Overrides of an environment's preset, typed: each key's value and
    /// bound (the limits above), checked when it is read.
    pub struct EnvOverrides {
        /// Swimming speed `v`.
        v | "speed": f64 = Bound::real(0.0, MAX_SPEED),
        /// RK4 time step.
        dt: f64 = Bound::real(MIN_DT, MAX_DT),
        /// Time between two decisions: a multiple of `dt` that divides the
        /// episode's duration `T` (which it keeps: a finer interval makes
        /// more decisions).
        decision_interval: f64 = Bound::above(0.0, MAX_DECISION_INTERVAL),
        /// Decisions per episode.
        decisions: usize = Bound::int(1, MAX_DECISIONS as u64),
        /// What the agent senses.
        observable: Observable = Bound::Choice(&["pair", "triple", "vorticity", "gradient"]),
        /// Which part of an unsteady flow's record episodes start in.
        split: Split = Bound::Choice(&["train", "test"]),
    }
}

impl EnvOverrides {
    /// Write the set values into `c` (speed, time step, decision interval,
    /// decisions, observable, split: a decision interval keeps the episode's
    /// duration), then check the whole config.
    pub fn apply(&self, c: &mut EnvConfig) -> Result<(), EnvError> {
        let bad =
            |key: &str, value: f64, why: String| EnvError::BadValue { key: key.into(), value: value.to_string(), why };
        if let Some(v) = self.v {
            c.speed = v;
        }
        if let Some(dt) = self.dt {
            c.dt = dt;
        }
        if let Some(d) = self.decision_interval {
            let ratio = d / c.dt;
            if !(ratio.round() >= 1.0 && (ratio - ratio.round()).abs() <= 1e-9 * ratio) {
                let why = format!("expected a multiple of dt = {} in (0, {MAX_DECISION_INTERVAL}]", c.dt);
                return Err(bad("decision_interval", d, why));
            }
            let t = c.episode_time();
            let n = (t / d).round();
            if !(n >= 1.0 && (t / d - n).abs() <= 1e-9 * (t / d)) {
                return Err(bad("decision_interval", d, format!("expected a divisor of the episode duration T = {t}")));
            }
            if n > MAX_DECISIONS as f64 {
                return Err(bad(
                    "decision_interval",
                    d,
                    format!("T = {t} would take {n} decisions of {d} (at most {MAX_DECISIONS} are allowed)"),
                ));
            }
            c.decision_interval = d;
            c.decisions = n as usize;
        }
        if let Some(n) = self.decisions {
            c.decisions = n;
        }
        if let Some(o) = self.observable {
            if !o.fits(c.dim()) {
                return Err(EnvError::ObservableDim { observable: o, dim: c.dim() });
            }
            c.observable = o;
        }
        if let Some(split) = self.split {
            c.set_split(split);
        }
        c.validate()
    }
}

pub use crate::flow::turb::TURB_FRAME_DT;

impl EnvConfig {
    /// The preset for `name` ([`EnvFlow::PRESET`]; the paper's are in
    /// docs/science.md §2), starting in the training split.
    pub fn preset(name: EnvName) -> Self {
        let p = name.preset_parts();
        let mut c = EnvConfig {
            name,
            speed: p.speed,
            dt: p.dt,
            decision_interval: p.decision_interval,
            decisions: p.decisions,
            observable: p.observable,
            split: Split::Train,
            start: StartTimes::ZERO,
        };
        c.set_split(Split::Train);
        c
    }

    /// Choose the part of an unsteady flow that episodes start in
    /// ([`EnvFlow::starts`]; TURB's record, docs/science.md §6: frames
    /// [0, 3500] start training episodes, [4000, 4500] test episodes).
    pub fn set_split(&mut self, split: Split) {
        self.split = split;
        self.start = self.name.starts(split);
    }

    pub fn dim(&self) -> usize {
        self.name.dim()
    }

    pub fn obs_dim(&self) -> usize {
        self.observable.len(self.dim())
    }

    /// Duration of an episode, `T`.
    pub fn episode_time(&self) -> f64 {
        self.decisions as f64 * self.decision_interval
    }

    /// RK4 substeps per decision (valid after [`Self::validate`]).
    pub fn substeps(&self) -> usize {
        (self.decision_interval / self.dt).round() as usize
    }

    /// Override one parameter by name, validating the value
    /// ([`EnvOverrides`] has the keys and their bounds).
    pub fn set(&mut self, key: &str, value: &str) -> Result<(), EnvError> {
        let mut o = EnvOverrides::default();
        o.set(key, value)?;
        o.apply(self)
    }

    /// [`Self::validate`], and a speed the score `Z/(vT)` can divide by:
    /// what every run that reports a score (training, evaluation) needs.
    pub fn validate_scored(&self) -> Result<(), EnvError> {
        self.validate()?;
        if self.speed < MIN_SCORED_SPEED {
            return Err(EnvError::BadValue {
                key: "v".into(),
                value: self.speed.to_string(),
                why: format!("a scored run needs v in [{MIN_SCORED_SPEED}, {MAX_SPEED}] (the score is Z/(vT))"),
            });
        }
        Ok(())
    }

    /// Check the whole config: every number within its limits (the constants
    /// above), a decision interval that is a whole number of time steps, an
    /// observable of the right dimension.
    pub fn validate(&self) -> Result<(), EnvError> {
        let bad = |key: &str, value: f64, why: &str| EnvError::BadValue {
            key: key.into(),
            value: value.to_string(),
            why: why.into(),
        };
        if !(0.0..=MAX_SPEED).contains(&self.speed) {
            return Err(bad("v", self.speed, &format!("expected a number in [0, {MAX_SPEED}]")));
        }
        if !(MIN_DT..=MAX_DT).contains(&self.dt) {
            return Err(bad("dt", self.dt, &format!("expected a number in [{MIN_DT}, {MAX_DT}]")));
        }
        if !(self.decision_interval > 0.0 && self.decision_interval <= MAX_DECISION_INTERVAL) {
            return Err(bad(
                "decision_interval",
                self.decision_interval,
                &format!("expected a number in (0, {MAX_DECISION_INTERVAL}]"),
            ));
        }
        let ratio = self.decision_interval / self.dt;
        let k = ratio.round();
        if !(self.decision_interval.is_finite() && k >= 1.0 && (ratio - k).abs() <= 1e-9 * ratio) {
            return Err(bad(
                "decision_interval",
                self.decision_interval,
                &format!("expected a multiple of dt = {} in (0, {MAX_DECISION_INTERVAL}]", self.dt),
            ));
        }
        if !(1..=MAX_DECISIONS).contains(&self.decisions) {
            return Err(bad(
                "decisions",
                self.decisions as f64,
                &format!("expected an integer in [1, {MAX_DECISIONS}]"),
            ));
        }
        let steps = k * self.decisions as f64;
        if steps > MAX_EPISODE_STEPS as f64 {
            return Err(EnvError::BadValue {
                key: "decisions".into(),
                value: self.decisions.to_string(),
                why: format!(
                    "{} decisions of {k} RK4 steps make {steps} steps per episode (at most {MAX_EPISODE_STEPS})",
                    self.decisions
                ),
            });
        }
        if !self.observable.fits(self.dim()) {
            return Err(EnvError::ObservableDim { observable: self.observable, dim: self.dim() });
        }
        Ok(())
    }
}

/// What [`Environment::open`] does when TURB's record is not in the data directory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IfMissing {
    /// Generate it (minutes of simulation; progress is reported).
    Generate,
    /// Refuse, saying how to make it (for answers that must come quickly).
    Fail,
}

/// A flow's velocity and row-major gradient `A[i][j] = ∂u_i/∂x_j` at
/// `(x, t)`, for code that does not know its dimension (pictures, bindings):
/// `x` has the flow's dimension.
pub type DynSampler = Box<dyn Fn(&[f64], f64) -> (Vec<f64>, Vec<f64>) + Send + Sync>;

impl FlowKind {
    /// The flow's dimension.
    pub fn dim(&self) -> usize {
        struct Dim;
        impl FlowVisitor for Dim {
            type Out = usize;
            fn visit<const D: usize, F: Flow<D> + EnvFlow<D>>(self, _: &F) -> usize {
                D
            }
        }
        self.visit(Dim)
    }

    /// A [`DynSampler`] of a copy of the flow (TURB's shares its record).
    pub fn sampler(&self) -> DynSampler {
        struct Make;
        impl FlowVisitor for Make {
            type Out = DynSampler;
            fn visit<const D: usize, F: Flow<D> + EnvFlow<D>>(self, flow: &F) -> DynSampler {
                let f = flow.clone();
                Box::new(move |x, t| {
                    let x: [f64; D] = std::array::from_fn(|d| x[d]);
                    let (u, a) = f.velocity_gradient(&x, t);
                    (u.to_vec(), a.iter().flatten().copied().collect())
                })
            }
        }
        self.visit(Make)
    }
}

/// A validated config joined to its flow.
#[derive(Debug, Clone)]
pub struct Environment {
    pub config: EnvConfig,
    pub flow: FlowKind,
}

impl Environment {
    /// An environment over a flow that needs no data (every one but
    /// TURB), with its preset flow parameters.
    pub fn analytic(config: EnvConfig) -> Result<Self, EnvError> {
        config.validate()?;
        let name = config.name;
        let flow = name.analytic_flow().ok_or_else(|| {
            EnvError::FlowUnavailable(name, format!("{name} needs its dataset; build it with the turb module"))
        })?;
        Ok(Self { config, flow })
    }

    /// The environment of `config` with its flow loaded: TGV and ABC are
    /// analytic; TURB opens the default record in `data_dir` (see
    /// [`crate::paths`]), generating it first when it is missing and
    /// `if_missing` allows, with `progress` told how it goes. Every binary
    /// builds its environments through this one constructor.
    pub fn open(
        config: EnvConfig,
        data_dir: &Path,
        if_missing: IfMissing,
        progress: &mut dyn FnMut(&crate::flow::turb::GenProgress),
    ) -> Result<Self, EnvError> {
        let name = config.name;
        let (path, command) = match name {
            EnvName::Turb => (crate::flow::turb::dataset_path(data_dir), "turb"),
            EnvName::Turb2d => (data_dir.join(crate::flow::turb2d::record_config().file_name()), "turb2d"),
            EnvName::Turb3d => (crate::flow::turb3d::record_path(data_dir), "turb3d"),
            _ => return Self::analytic(config),
        };
        if if_missing == IfMissing::Fail && !path.exists() {
            return Err(EnvError::FlowUnavailable(
                name,
                format!("no {name} record at {} (make it with `rlflow-cli flow generate {command}`)", path.display()),
            ));
        }
        let unavailable = |e: rlflow_dns::dataset::DatasetError| EnvError::FlowUnavailable(name, e.to_string());
        if name == EnvName::Turb3d {
            let cfg = crate::flow::turb3d::Turb3dRecordConfig::default();
            let flow = crate::flow::turb3d::ensure_record_with(data_dir, &cfg, progress).map_err(unavailable)?;
            return Self::turb3d(config, flow);
        }
        let ds = if name == EnvName::Turb2d {
            crate::flow::turb2d::record_config()
        } else {
            crate::flow::turb::TurbDatasetConfig::default()
        };
        let flow = crate::flow::turb::ensure_dataset_with(data_dir, &ds, progress).map_err(unavailable)?;
        Self::turb(config, flow)
    }

    /// The TURB3D environment over a loaded record. Every episode of
    /// `config`'s split must lie inside the record.
    pub fn turb3d(config: EnvConfig, flow: Turb3dFlow) -> Result<Self, EnvError> {
        config.validate()?;
        if config.name != EnvName::Turb3d {
            return Err(EnvError::FlowUnavailable(config.name, "a TURB3D record serves only the TURB3D env".into()));
        }
        let end = config.start.last + config.episode_time();
        if end > flow.duration() + 1e-9 {
            return Err(EnvError::FlowUnavailable(
                EnvName::Turb3d,
                format!("episodes run to t = {end} but the record ends at t = {}", flow.duration()),
            ));
        }
        Ok(Self { config, flow: FlowKind::Turb3d(flow) })
    }

    /// The TURB (or TURB2D) environment over a loaded dataset (see
    /// [`crate::flow::turb::ensure_dataset`]). Every episode of `config`'s
    /// split must lie inside the record.
    pub fn turb(config: EnvConfig, flow: TurbFlow) -> Result<Self, EnvError> {
        config.validate()?;
        let name = config.name;
        if !matches!(name, EnvName::Turb | EnvName::Turb2d) {
            return Err(EnvError::FlowUnavailable(name, "a TURB dataset serves only the TURB and TURB2D envs".into()));
        }
        let end = config.start.last + config.episode_time();
        if end > flow.duration() + 1e-9 {
            return Err(EnvError::FlowUnavailable(
                name,
                format!("episodes run to t = {end} but the record ends at t = {}", flow.duration()),
            ));
        }
        let flow = if name == EnvName::Turb2d { FlowKind::Turb2d(Turb2dFlow(flow)) } else { FlowKind::Turb(flow) };
        Ok(Self { config, flow })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flow::Gradient;

    #[test]
    fn presets_hold_the_papers_numbers() {
        let t = EnvConfig::preset(EnvName::Tgv);
        assert_eq!((t.speed, t.dt, t.substeps(), t.decisions, t.episode_time()), (0.25, 0.01, 100, 40, 40.0));
        let a = EnvConfig::preset(EnvName::Abc);
        assert_eq!((a.speed, a.substeps(), a.decisions), (1.5, 10, 200));
        assert!((a.episode_time() - 20.0).abs() < 1e-12);
        let u = EnvConfig::preset(EnvName::Turb);
        assert_eq!((u.speed, u.substeps(), u.decisions, u.obs_dim()), (2.0, 1, 500, 3));
        assert_eq!(u.start.count(), 3501);
        for n in EnvName::ALL {
            EnvConfig::preset(n).validate().unwrap();
        }
    }

    #[test]
    fn the_recorded_envs_are_the_turbulent_ones() {
        let recorded: Vec<EnvName> = EnvName::ALL.into_iter().filter(|e| e.is_recorded()).collect();
        assert_eq!(recorded, [EnvName::Turb, EnvName::Turb3d, EnvName::Turb2d]);
    }

    #[test]
    fn recorded_envs_say_how_to_make_a_missing_record_and_fit_their_records() {
        let dir = rlflow_dns::dataset::testing::temp_dir("env-records");
        for (name, command) in [(EnvName::Turb, "turb"), (EnvName::Turb2d, "turb2d"), (EnvName::Turb3d, "turb3d")] {
            let e = Environment::open(EnvConfig::preset(name), &dir, IfMissing::Fail, &mut |_| {}).unwrap_err();
            let msg = e.to_string();
            assert!(msg.contains(&format!("rlflow-cli flow generate {command}")), "{name}: {msg}");
            assert!(Environment::analytic(EnvConfig::preset(name)).is_err(), "{name} needs its record");
        }
        // Every split's episodes end inside the default records, and test
        // episodes start after every training episode has ended.
        let span = |frames: usize, dt: f64| (frames - 1) as f64 * dt;
        let (turb, turb2d) = (crate::flow::turb::TurbDatasetConfig::default(), crate::flow::turb2d::record_config());
        let turb3d = crate::flow::turb3d::Turb3dRecordConfig::default();
        for (name, duration) in [
            (EnvName::Turb, span(turb.frames, turb.frame_dt)),
            (EnvName::Turb2d, span(turb2d.frames, turb2d.frame_dt)),
            (EnvName::Turb3d, span(turb3d.frames, turb3d.frame_dt)),
        ] {
            for split in [Split::Train, Split::Test] {
                let mut c = EnvConfig::preset(name);
                c.set_split(split);
                let end = c.start.last + c.episode_time();
                assert!(end <= duration + 1e-9, "{name} {split}: episodes end at {end}, the record at {duration}");
            }
            let (train, test) = (name.starts(Split::Train), name.starts(Split::Test));
            assert!(
                train.last + EnvConfig::preset(name).episode_time() <= test.first + 1e-9,
                "{name}: train and test overlap"
            );
        }
    }

    #[test]
    fn names_parse_in_any_case_and_bad_ones_are_named() {
        assert_eq!("tgv".parse::<EnvName>(), Ok(EnvName::Tgv));
        assert_eq!("Turb".parse::<EnvName>(), Ok(EnvName::Turb));
        let e = "TGW".parse::<EnvName>().unwrap_err().to_string();
        assert!(e.starts_with(r#"unknown env "TGW" (expected TGV, ABC, TURB"#), "{e}");
        assert!(EnvName::ALL.iter().all(|n| e.contains(n.as_str())), "every name is listed: {e}");
    }

    #[test]
    fn overrides_are_validated() {
        let mut c = EnvConfig::preset(EnvName::Tgv);
        c.set("decision_interval", "0.1").unwrap();
        assert_eq!((c.substeps(), c.decisions), (10, 400));
        assert!((c.episode_time() - 40.0).abs() < 1e-9);
        for (k, v) in [
            ("decision_interval", "0.015"),
            ("decision_interval", "0.3"),
            ("decision_interval", "0"),
            ("dt", "NaN"),
            ("v", "-1"),
            ("decisions", "0"),
            ("observable", "vorticity"),
        ] {
            let mut c = EnvConfig::preset(EnvName::Tgv);
            let e = c.set(k, v).unwrap_err().to_string();
            assert!(e.contains(v) || e.contains("vorticity"), "{e}");
        }
        assert!(matches!(c.set("speeed", "1"), Err(EnvError::UnknownKey(..))));
    }

    #[test]
    fn observable_matrix_inverts_compute() {
        // A TGV-shaped gradient and a general incompressible 2D one.
        let a2: Gradient<2> = [[0.3, -0.2], [0.2, -0.3]];
        let mut o = [0.0; 2];
        Observable::Pair.compute(&a2, &mut o);
        assert_eq!(Observable::Pair.matrix(&o, 2), vec![0.3, -0.2, 0.2, -0.3]);
        let b2: Gradient<2> = [[0.3, -0.7], [0.1, -0.3]];
        let mut o3 = [0.0; 3];
        Observable::Triple.compute(&b2, &mut o3);
        assert_eq!(Observable::Triple.matrix(&o3, 2), vec![0.3, -0.7, 0.1, -0.3]);
        let a3: Gradient<3> = [[0.0, 1.0, 2.0], [3.0, 0.0, 4.0], [5.0, 6.0, 0.0]];
        Observable::Vorticity.compute(&a3, &mut o3);
        let w = Observable::Vorticity.matrix(&o3, 3);
        for i in 0..3 {
            for j in 0..3 {
                assert!((w[i * 3 + j] - 0.5 * (a3[i][j] - a3[j][i])).abs() < 1e-15);
            }
        }
    }
}
