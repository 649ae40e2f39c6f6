//! Argument parsers shared by the subcommands: each names the bad value and
//! what is allowed, so clap can print it on one line.

use rlflow_core::env::{EnvName, Split};
use rlflow_core::protocol::Protocol;
use rlflow_core::spec::{BestRule, SpecError, Variant};

pub fn env_name(s: &str) -> Result<EnvName, String> {
    s.parse().map_err(|e: rlflow_core::env::EnvError| e.to_string())
}

pub fn split(s: &str) -> Result<Split, String> {
    s.parse().map_err(|e: rlflow_core::env::PresetError| e.to_string())
}

pub fn variant(s: &str) -> Result<Variant, String> {
    s.parse().map_err(|e: SpecError| e.to_string())
}

pub fn best_rule(s: &str) -> Result<BestRule, String> {
    s.parse().map_err(|e: SpecError| e.to_string())
}

pub fn protocol(s: &str) -> Result<Protocol, String> {
    s.parse().map_err(|e: SpecError| e.to_string())
}

pub fn positive_usize(s: &str) -> Result<usize, String> {
    match s.trim().parse::<i128>() {
        Ok(n) if n >= 1 && n <= usize::MAX as i128 => Ok(n as usize),
        Ok(n) => Err(format!("{n} is not allowed (expected an integer ≥ 1)")),
        Err(_) => Err(format!("{s:?} is not an integer (expected an integer ≥ 1)")),
    }
}

/// A seed: `[0, MAX_SEED]` (the largest a server stores).
pub fn seed(s: &str) -> Result<u64, String> {
    let max = rlflow_core::spec::MAX_SEED;
    match s.trim().parse::<i128>() {
        Ok(n) if n >= 0 && n <= max as i128 => Ok(n as u64),
        Ok(n) => Err(format!("{n} is not allowed (expected an integer in [0, {max}])")),
        Err(_) => Err(format!("{s:?} is not an integer (expected an integer in [0, {max}])")),
    }
}

/// Seeds in the order given (a type of its own: clap reads a `Vec` as
/// repeated values).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SeedList(pub Vec<u64>);

/// A list of seeds, `0-9` or `0,3,5` or both (`0-4,10`): distinct, in
/// `[0, MAX_SEED]`, at most `MAX_SEEDS` of them, in the order given.
pub fn seed_list(s: &str) -> Result<SeedList, String> {
    let (max_seeds, max) = (rlflow_core::spec::MAX_SEEDS as usize, rlflow_core::spec::MAX_SEED);
    let expected = format!("expected seeds in [0, {max}] as a list like 0-9 or 0,3,5, at most {max_seeds} of them");
    let mut seeds: Vec<u64> = Vec::new();
    for item in s.split(',').map(str::trim) {
        let (lo, hi) = match item.split_once('-') {
            Some((lo, hi)) => (seed(lo)?, seed(hi)?),
            None => {
                let one = seed(item).map_err(|_| format!("{item:?} is not a seed or a range ({expected})"))?;
                (one, one)
            }
        };
        if lo > hi {
            return Err(format!("{item:?} is an empty range ({expected})"));
        }
        if hi - lo >= max_seeds as u64 || seeds.len() + (hi - lo) as usize >= max_seeds {
            return Err(format!("{s:?} has more than {max_seeds} seeds ({expected})"));
        }
        for k in lo..=hi {
            if seeds.contains(&k) {
                return Err(format!("seed {k} appears twice in {s:?} ({expected})"));
            }
            seeds.push(k);
        }
    }
    Ok(SeedList(seeds))
}

/// Episodes of one evaluation: `[1, MAX_EVAL_EPISODES]`.
pub fn eval_episodes(s: &str) -> Result<usize, String> {
    let max = rlflow_core::spec::MAX_EVAL_EPISODES;
    match s.trim().parse::<i128>() {
        Ok(n) if n >= 1 && n <= max as i128 => Ok(n as usize),
        _ => Err(format!("{s:?} is not allowed (expected an integer in [1, {max}])")),
    }
}

/// A surfing horizon τ: `[0, MAX_TAU]`.
pub fn tau(s: &str) -> Result<f64, String> {
    let max = rlflow_core::policy::MAX_TAU;
    match s.trim().parse::<f64>() {
        Ok(x) if (0.0..=max).contains(&x) => Ok(x),
        _ => Err(format!("{s:?} is not allowed (expected a number in [0, {max}])")),
    }
}

pub fn positive_f64(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
        _ => Err(format!("{s:?} is not allowed (expected a finite number > 0)")),
    }
}

/// `KEY=V1,V2,…`, `KEY=LO..HI` or `KEY=log:LO..HI`: one swept parameter.
pub fn rung_score(s: &str) -> Result<rlflow_core::sweep::RungScore, String> {
    s.parse().map_err(|e: rlflow_core::spec::SpecError| e.to_string())
}

pub fn sweep_param(s: &str) -> Result<rlflow_core::sweep::SweepParam, String> {
    s.parse().map_err(|e: rlflow_core::spec::SpecError| e.to_string())
}

/// `KEY=VALUE`, validated later by whoever owns the key.
pub fn key_value(s: &str) -> Result<(String, String), String> {
    match s.split_once('=') {
        Some((k, v)) if !k.trim().is_empty() => Ok((k.trim().to_string(), v.trim().to_string())),
        _ => Err(format!("{s:?} is not KEY=VALUE")),
    }
}

/// τ values given as one comma-separated argument.
#[derive(Debug, Clone, PartialEq)]
pub struct TauList(pub Vec<f64>);

/// A comma-separated list of τ values.
pub fn tau_list(s: &str) -> Result<TauList, String> {
    let taus = s.split(',').map(|t| tau(t).map_err(|e| format!("in tau list: {e}"))).collect::<Result<Vec<_>, _>>()?;
    if taus.is_empty() {
        return Err("empty tau list".into());
    }
    Ok(TauList(taus))
}
