//! Adam (Kingma & Ba 2015) over a flat parameter vector.
//!
//! The learning rate is passed to every step rather than stored, because PPO
//! anneals it linearly and the schedule belongs to the learner.

/// Adam's moments and step count: everything a checkpoint must keep.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Adam {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub m: Vec<f64>,
    pub v: Vec<f64>,
    pub t: u64,
}

impl Adam {
    /// Zero moments for `n` parameters.
    pub fn new(n: usize, eps: f64) -> Self {
        Self { beta1: 0.9, beta2: 0.999, eps, m: vec![0.0; n], v: vec![0.0; n], t: 0 }
    }

    /// One step of size `lr` against `grad` (the gradient of a loss to minimise).
    pub fn step(&mut self, params: &mut [f64], grad: &[f64], lr: f64) {
        assert!(params.len() == self.m.len() && grad.len() == self.m.len(), "adam: length mismatch");
        self.t += 1;
        let (b1, b2) = (self.beta1, self.beta2);
        // Bias corrections folded into the step size, as in the paper's
        // "efficient version" (and PyTorch): one multiply per parameter less.
        let bc1 = 1.0 - b1.powi(self.t.min(i32::MAX as u64) as i32);
        let bc2 = 1.0 - b2.powi(self.t.min(i32::MAX as u64) as i32);
        let step = lr / bc1;
        let bc2_sqrt = bc2.sqrt();
        for (((p, &g), m), v) in params.iter_mut().zip(grad).zip(self.m.iter_mut()).zip(self.v.iter_mut()) {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *p -= step * *m / ((*v).sqrt() / bc2_sqrt + self.eps);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_step_moves_each_parameter_by_lr_against_its_gradient_sign() {
        // After one step m̂ = g and v̂ = g², so Δp = −lr · g / (|g| + eps).
        let mut adam = Adam::new(3, 1e-8);
        let mut p = vec![1.0, 2.0, 3.0];
        adam.step(&mut p, &[0.5, -2.0, 0.0], 0.1);
        assert!((p[0] - 0.9).abs() < 1e-7 && (p[1] - 2.1).abs() < 1e-7 && p[2] == 3.0, "{p:?}");
    }

    #[test]
    fn minimises_a_quadratic() {
        let mut adam = Adam::new(2, 1e-8);
        let mut p = vec![3.0, -4.0];
        for _ in 0..2000 {
            let g = vec![2.0 * p[0], 20.0 * p[1]];
            adam.step(&mut p, &g, 0.05);
        }
        assert!(p[0].abs() < 1e-3 && p[1].abs() < 1e-3, "{p:?}");
    }
}
