//! Adam (Kingma & Ba), as candle_nn's `AdamW` with no weight decay, computed in one pass over
//! each variable's values instead of ten tensor operations (measured: 8.2 ms of a 56 ms PPO
//! minibatch step with candle's, about 1 ms with this one).

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};

/// The optimizer: per variable, the first and second moment estimates, f32.
pub struct Adam {
    vars: Vec<Moments>,
    step: i32,
    learning_rate: f64,
    beta1: f64,
    beta2: f64,
    epsilon: f64,
}

struct Moments {
    var: Var,
    first: Vec<f32>,
    second: Vec<f32>,
}

impl Adam {
    /// PyTorch's and candle's defaults: beta1 0.9, beta2 0.999, epsilon 1e-8.
    pub fn new(vars: Vec<Var>, learning_rate: f64) -> Adam {
        let vars = vars
            .into_iter()
            .map(|var| {
                // The moments and the update are f32: a variable of another type would not train.
                assert_eq!(var.dtype(), candle_core::DType::F32, "Adam trains f32 variables");
                let n = var.elem_count();
                Moments { var, first: vec![0.0; n], second: vec![0.0; n] }
            })
            .collect();
        Adam { vars, step: 0, learning_rate, beta1: 0.9, beta2: 0.999, epsilon: 1e-8 }
    }

    /// Sets the learning rate of the next steps (the schedules change it per iteration).
    pub fn set_learning_rate(&mut self, learning_rate: f64) {
        self.learning_rate = learning_rate;
    }

    /// One step along `grads` (variables without a gradient stay as they are).
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step += 1;
        let (b1, b2) = (self.beta1 as f32, self.beta2 as f32);
        let unbias_first = (1.0 / (1.0 - self.beta1.powi(self.step))) as f32;
        let unbias_second = (1.0 / (1.0 - self.beta2.powi(self.step))) as f32;
        let (lr, eps) = (self.learning_rate as f32, self.epsilon as f32);
        for m in &mut self.vars {
            let Some(g) = grads.get(m.var.as_tensor()) else { continue };
            let g = g.flatten_all()?.to_vec1::<f32>()?;
            let mut theta = m.var.as_tensor().flatten_all()?.to_vec1::<f32>()?;
            for i in 0..theta.len() {
                m.first[i] = b1 * m.first[i] + (1.0 - b1) * g[i];
                m.second[i] = b2 * m.second[i] + (1.0 - b2) * g[i] * g[i];
                theta[i] -= lr * (m.first[i] * unbias_first) / ((m.second[i] * unbias_second).sqrt() + eps);
            }
            let shape = m.var.as_tensor().shape().clone();
            m.var.set(&Tensor::from_vec(theta, shape, m.var.device())?)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use candle_nn::Optimizer;

    /// The same steps as candle_nn's AdamW without weight decay, to float rounding.
    #[test]
    fn matches_candles_adamw() {
        let start = Tensor::new(&[[0.3f32, -1.2, 2.0], [0.5, 0.0, -0.7]], &Device::Cpu).unwrap();
        let (ours_var, theirs_var) = (Var::from_tensor(&start).unwrap(), Var::from_tensor(&start).unwrap());
        let mut ours = Adam::new(vec![ours_var.clone()], 0.01);
        let params = candle_nn::ParamsAdamW { lr: 0.01, weight_decay: 0.0, ..Default::default() };
        let mut theirs = candle_nn::AdamW::new(vec![theirs_var.clone()], params).unwrap();
        for k in 0..50 {
            // A moving quadratic bowl: the gradient changes sign and size from step to step.
            let target = (k as f64 * 0.3).sin();
            for (var, step) in [(&ours_var, 0), (&theirs_var, 1)] {
                let loss = (var.as_tensor() - target).unwrap().sqr().unwrap().sum_all().unwrap();
                let grads = loss.backward().unwrap();
                if step == 0 { ours.step(&grads).unwrap() } else { theirs.step(&grads).unwrap() }
            }
        }
        let diff = (ours_var.as_tensor() - theirs_var.as_tensor()).unwrap().abs().unwrap().max_all().unwrap();
        let diff = diff.to_scalar::<f32>().unwrap();
        assert!(diff < 1e-5, "Adam differs from candle's AdamW by {diff}");
        let moved =
            (ours_var.as_tensor() - &start).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(moved > 0.1, "the steps moved the variable ({moved})");
    }
}
