//! What an environment is made of besides its flow: what the agent senses
//! ([`Observable`]), when episodes start ([`Split`], [`StartTimes`]), a
//! preset's numbers ([`Preset`]), and what a flow says of itself to be
//! registered as an environment ([`EnvFlow`]). It sits below both the flows
//! (which implement [`EnvFlow`] in their modules) and `env` (the registry
//! that reads it), and depends on neither.

use std::fmt;
use std::str::FromStr;

/// A name that does not parse ([`Observable`], [`Split`]); `env::EnvError` wraps it.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PresetError {
    #[error("unknown observable {0:?} (expected pair, triple, vorticity or gradient)")]
    UnknownObservable(String),
    #[error("invalid value {0:?} for split: expected train or test")]
    UnknownSplit(String),
}

/// What an environment needs of its flow beyond `Flow`: the preset and the
/// facts that the baselines and the learners read. Each flow implements it
/// in its own module of the flows, next to its physics.
pub trait EnvFlow<const D: usize>: Sized + 'static {
    /// One line for listings: the flow and its parameters.
    const ABOUT: &'static str;
    /// The preset's agent parameters.
    const PRESET: Preset;
    /// The surfing baseline's τ* (the paper's Fig. 5 for its flows;
    /// `rlflow-cli sweep-tau` measures it for a new one).
    const TAU_STAR: f64;
    /// The paper environment whose learner hyperparameters (batch shapes,
    /// discount factors, κ rates, default budgets) this one takes.
    const LEARNERS: PaperEnv;

    /// Start times of the episodes of each split; a steady flow starts every
    /// episode at `t = 0`.
    fn starts(split: Split) -> StartTimes {
        let _ = split;
        StartTimes::ZERO
    }

    /// The flow with its preset parameters when it needs no data; `None` for
    /// a flow built from a record (`Environment::open` loads it).
    fn analytic() -> Option<Self>;
}

/// The agent parameters of a preset (an `EnvConfig` without its name,
/// split and start times).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Preset {
    pub speed: f64,
    pub dt: f64,
    pub decision_interval: f64,
    pub decisions: usize,
    pub observable: Observable,
}

/// The paper's three environments. Every environment borrows its learners'
/// hyperparameters from one of them ([`EnvFlow::LEARNERS`]) until it is
/// tuned on its own, so a learner's presets are written for these three only.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum PaperEnv {
    Tgv,
    Abc,
    Turb,
}

impl PaperEnv {
    pub const ALL: [PaperEnv; 3] = [PaperEnv::Tgv, PaperEnv::Abc, PaperEnv::Turb];
}

/// What the agent senses: a function of the local velocity gradient `A`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Observable {
    /// 2D `(∂x u_x, ∂z u_x)`: all of `A` in TGV, where `∂x u_z = −∂z u_x`.
    Pair,
    /// 2D `(∂x u_x, ∂x u_z, ∂z u_x)`: all of `A` in an incompressible 2D flow.
    Triple,
    /// 3D vorticity `(ω_x, ω_y, ω_z)`, i.e. the antisymmetric part of `A`.
    Vorticity,
    /// Every component of `A`, row-major.
    Gradient,
}

impl fmt::Display for Observable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Observable::Pair => "pair",
            Observable::Triple => "triple",
            Observable::Vorticity => "vorticity",
            Observable::Gradient => "gradient",
        })
    }
}

impl FromStr for Observable {
    type Err = PresetError;
    fn from_str(s: &str) -> Result<Self, PresetError> {
        match s.to_ascii_lowercase().as_str() {
            "pair" => Ok(Observable::Pair),
            "triple" => Ok(Observable::Triple),
            "vorticity" => Ok(Observable::Vorticity),
            "gradient" => Ok(Observable::Gradient),
            _ => Err(PresetError::UnknownObservable(s.to_string())),
        }
    }
}

impl Observable {
    /// Number of components in dimension `dim`.
    pub fn len(self, dim: usize) -> usize {
        match self {
            Observable::Pair => 2,
            Observable::Triple => 3,
            Observable::Vorticity => 3,
            Observable::Gradient => dim * dim,
        }
    }

    /// Whether this observable is defined in dimension `dim`.
    pub fn fits(self, dim: usize) -> bool {
        match self {
            Observable::Pair | Observable::Triple => dim == 2,
            Observable::Vorticity => dim == 3,
            Observable::Gradient => true,
        }
    }

    /// The observation for gradient `a`, written into `out` (length [`Self::len`]).
    #[inline]
    pub fn compute<const D: usize>(self, a: &[[f64; D]; D], out: &mut [f64]) {
        match self {
            Observable::Pair => {
                out[0] = a[0][0];
                out[1] = a[0][1];
            }
            Observable::Triple => {
                out[0] = a[0][0];
                out[1] = a[1][0];
                out[2] = a[0][1];
            }
            Observable::Vorticity => {
                out[0] = a[2][1] - a[1][2];
                out[1] = a[0][2] - a[2][0];
                out[2] = a[1][0] - a[0][1];
            }
            Observable::Gradient => {
                for i in 0..D {
                    out[i * D..(i + 1) * D].copy_from_slice(&a[i]);
                }
            }
        }
    }

    /// The matrix `G` that this observation stands for (row-major, `dim × dim`):
    /// the surfing policy's input. `Pair` and `Triple` rebuild the full gradient
    /// (using TGV's symmetry and incompressibility), `Vorticity` its
    /// antisymmetric part `½(A − Aᵀ)`.
    pub fn matrix(self, obs: &[f64], dim: usize) -> Vec<f64> {
        match self {
            Observable::Pair => vec![obs[0], obs[1], -obs[1], -obs[0]],
            Observable::Triple => vec![obs[0], obs[2], obs[1], -obs[0]],
            Observable::Vorticity => {
                let (wx, wy, wz) = (0.5 * obs[0], 0.5 * obs[1], 0.5 * obs[2]);
                vec![0.0, -wz, wy, wz, 0.0, -wx, -wy, wx, 0.0]
            }
            Observable::Gradient => obs[..dim * dim].to_vec(),
        }
    }
}

/// Which part of an unsteady flow's record an episode may start in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Test,
}

impl FromStr for Split {
    type Err = PresetError;
    fn from_str(s: &str) -> Result<Self, PresetError> {
        match s.to_ascii_lowercase().as_str() {
            "train" => Ok(Split::Train),
            "test" => Ok(Split::Test),
            _ => Err(PresetError::UnknownSplit(s.into())),
        }
    }
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Split::Train => "train",
            Split::Test => "test",
        })
    }
}

/// Episode start times: uniform over `first, first + step, …, last`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StartTimes {
    pub first: f64,
    pub last: f64,
    pub step: f64,
}

impl StartTimes {
    /// Every episode starts at `t = 0` (steady flows).
    pub const ZERO: StartTimes = StartTimes { first: 0.0, last: 0.0, step: 1.0 };

    /// Number of distinct start times.
    pub fn count(&self) -> u64 {
        ((self.last - self.first) / self.step).round() as u64 + 1
    }

    pub fn time(&self, k: u64) -> f64 {
        self.first + k as f64 * self.step
    }
}
