//! The networks' layers as single operations of candle's graph: ELU (alpha 1) in one pass forward
//! and one backward, and the dense layer `ELU(x Wᵀ + b)` (or without the ELU) in one node.
//!
//! candle's own `Tensor::elu` computes its gradient from eight element-wise passes, each into a
//! fresh tensor (a zero tensor, two comparisons, their conversions to f32, a shift, a sum, the
//! product with the incoming gradient), and a layer built from `matmul`, `t`, `broadcast_add` and
//! `elu` is four nodes, each of whose gradients is accumulated into a fresh zero tensor. Over the
//! PPO update's activations of 384-1,536 rows by 256-512 columns those passes were a sizeable share
//! of the update (`fame bench train` prints the three side by side). The gradient needs only the
//! output: ELU's derivative is 1 where y > 0 and y + 1 elsewhere.

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};

/// ELU with alpha 1: x for x > 0, e^x - 1 otherwise; differentiable in candle's graphs.
pub fn elu(x: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op1(Elu)
}

struct Elu;

/// The f32 elements of a contiguous storage.
fn contiguous_f32<'s>(storage: &'s CpuStorage, layout: &Layout, op: &str) -> Result<&'s [f32]> {
    let CpuStorage::F32(data) = storage else {
        candle_core::bail!("{op}: f32 tensors only, got {:?}", storage.dtype());
    };
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => candle_core::bail!("{op}: a contiguous tensor only"),
    }
}

impl CustomOp1 for Elu {
    fn name(&self) -> &'static str {
        "elu"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(storage, layout, "elu")?;
        // The same expression as candle's (e^x - 1, not expm1), so both give the same values.
        let y: Vec<f32> = x.iter().map(|&v| if v.is_sign_positive() { v } else { v.exp() - 1.0 }).collect();
        Ok((CpuStorage::F32(y), layout.shape().clone()))
    }

    fn bwd(&self, _x: &Tensor, y: &Tensor, grad_y: &Tensor) -> Result<Option<Tensor>> {
        elu_gradient(y, grad_y).map(Some)
    }
}

/// dL/dx from ELU's output y and dL/dy, in one pass.
fn elu_gradient(y: &Tensor, grad_y: &Tensor) -> Result<Tensor> {
    y.contiguous()?.apply_op2_no_bwd(&grad_y.contiguous()?, &EluGradient)
}

struct EluGradient;

impl CustomOp2 for EluGradient {
    fn name(&self) -> &'static str {
        "elu-gradient"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let y = contiguous_f32(s1, l1, "elu-gradient")?;
        let grad = contiguous_f32(s2, l2, "elu-gradient")?;
        if l1.shape() != l2.shape() {
            candle_core::bail!("elu-gradient: output {:?} and gradient {:?} differ", l1.shape(), l2.shape());
        }
        // y > 0 exactly where x > 0; at x = 0 both branches give 1.
        let out: Vec<f32> = y.iter().zip(grad).map(|(&y, &g)| if y > 0.0 { g } else { g * (y + 1.0) }).collect();
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// The dense layer `x Wᵀ + b` of `x` (rows, in), `W` (out, in) and `b` (out), followed by ELU
/// where `elu`, as one node of the graph (the layout of `nn.Linear`).
pub fn dense(x: &Tensor, weight: &Tensor, bias: &Tensor, elu: bool) -> Result<Tensor> {
    x.contiguous()?.apply_op3(weight, bias, Dense { elu })
}

struct Dense {
    elu: bool,
}

impl CustomOp3 for Dense {
    fn name(&self) -> &'static str {
        "dense"
    }

    fn cpu_fwd(
        &self,
        x: &CpuStorage,
        x_layout: &Layout,
        weight: &CpuStorage,
        weight_layout: &Layout,
        bias: &CpuStorage,
        bias_layout: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (&[rows, inputs], &[outputs, weight_inputs]) = (x_layout.dims(), weight_layout.dims()) else {
            candle_core::bail!("dense: x {:?} and W {:?} must be matrices", x_layout.shape(), weight_layout.shape());
        };
        if inputs != weight_inputs || bias_layout.dims() != [outputs] {
            candle_core::bail!(
                "dense: x {:?}, W {:?} and b {:?} do not fit",
                x_layout.shape(),
                weight_layout.shape(),
                bias_layout.shape()
            );
        }
        // candle's own matrix product (the same kernel as `Tensor::matmul`), with W read transposed.
        let product = x.matmul(weight, (1, rows, outputs, inputs), x_layout, &weight_layout.transpose(0, 1)?)?;
        let CpuStorage::F32(mut y) = product else {
            candle_core::bail!("dense: f32 tensors only, got {:?}", x.dtype());
        };
        let b = contiguous_f32(bias, bias_layout, "dense")?;
        for row in y.chunks_exact_mut(outputs) {
            for (v, b) in row.iter_mut().zip(b) {
                let pre = *v + b;
                *v = if self.elu && !pre.is_sign_positive() { pre.exp() - 1.0 } else { pre };
            }
        }
        Ok((CpuStorage::F32(y), Shape::from((rows, outputs))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        weight: &Tensor,
        _bias: &Tensor,
        y: &Tensor,
        grad_y: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        // The gradient at the pre-activation; detached operands, so these products add no nodes.
        let grad_pre = if self.elu { elu_gradient(y, grad_y)? } else { grad_y.detach() };
        // The products candle's own nodes compute, operand for operand (dW as (xᵀ G)ᵀ, not Gᵀ x),
        // so that a run gives the same bits as before the fusion: training stays fixed by its seed.
        let grad_x = grad_pre.matmul(&weight.detach())?;
        let grad_weight = x.detach().t()?.matmul(&grad_pre)?.t()?;
        let grad_bias = column_sums(&grad_pre)?;
        Ok((Some(grad_x), Some(grad_weight), Some(grad_bias)))
    }
}

/// The column sums of a matrix (the bias's gradient), row by row. candle's `sum(0)` adds the same
/// elements in the same order (each column from the first row down, from zero), so the bits are
/// the same; but it maps every element's index through two divisions first, which made it a
/// seventh of the PPO update (perf, 2026-12-21).
fn column_sums(matrix: &Tensor) -> Result<Tensor> {
    matrix.contiguous()?.apply_op1_no_bwd(&ColumnSums)
}

struct ColumnSums;

impl CustomOp1 for ColumnSums {
    fn name(&self) -> &'static str {
        "column-sums"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let &[_, columns] = layout.dims() else {
            candle_core::bail!("column-sums: a matrix only, got {:?}", layout.shape());
        };
        let m = contiguous_f32(storage, layout, "column-sums")?;
        let mut sums = vec![0.0f32; columns];
        for row in m.chunks_exact(columns.max(1)) {
            for (s, v) in sums.iter_mut().zip(row) {
                *s += v;
            }
        }
        Ok((CpuStorage::F32(sums), Shape::from(columns)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    /// Values and gradients as candle's own ELU, to the bit, through a loss that weights every
    /// element differently (so a wrong element cannot hide in a sum), across zero and both signs.
    #[test]
    fn the_fused_elu_gives_candles_values_and_gradients() {
        let device = Device::Cpu;
        let x: Vec<f32> = (0..600).map(|k| ((k as f32) * 0.731).sin() * 4.0 - 0.5).chain([0.0, -0.0, 1e-8]).collect();
        let n = x.len();
        let weights = Tensor::from_vec((0..n).map(|k| 1.0 + (k % 7) as f32).collect::<Vec<f32>>(), n, &device).unwrap();
        let run = |fused: bool| {
            let v = Var::from_tensor(&Tensor::from_vec(x.clone(), (3, n / 3), &device).unwrap()).unwrap();
            let scaled = (v.as_tensor() * 1.5).unwrap();
            let y = if fused { elu(&scaled).unwrap() } else { scaled.elu(1.0).unwrap() };
            let loss = (y.flatten_all().unwrap() * &weights).unwrap().sqr().unwrap().sum_all().unwrap();
            let grads = loss.backward().unwrap();
            let g = grads.get(v.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
            (y.flatten_all().unwrap().to_vec1::<f32>().unwrap(), g)
        };
        let (y_fused, g_fused) = run(true);
        let (y_candle, g_candle) = run(false);
        assert_eq!(y_fused, y_candle, "the same expression, the same values");
        assert_eq!(g_fused, g_candle, "the same expressions, the same gradients");
        assert!(g_candle.iter().any(|g| *g < -1.0) && g_candle.iter().any(|g| *g > 1.0), "both signs exercised");
    }

    #[test]
    fn other_types_are_refused_with_the_reason() {
        let x = Tensor::new(&[1.0f64, -1.0], &Device::Cpu).unwrap();
        let e = elu(&x).err().unwrap().to_string();
        assert!(e.contains("f32 tensors only"), "{e}");
    }

    /// The fused layer gives what candle's four nodes give (matmul, transpose, bias, ELU), to the
    /// bit: values and the gradients of x, W and b, with and without the ELU, in a two-layer graph.
    #[test]
    fn the_fused_dense_layer_gives_candles_values_and_gradients() {
        let device = Device::Cpu;
        let filled = |rows: usize, cols: usize, phase: f32| {
            let v: Vec<f32> = (0..rows * cols).map(|k| ((k as f32) * 0.37 + phase).sin()).collect();
            Var::from_tensor(&Tensor::from_vec(v, (rows, cols), &device).unwrap()).unwrap()
        };
        let (x, w1, w2) = (filled(17, 9, 0.1), filled(13, 9, 0.7), filled(5, 13, 1.3));
        let b1 =
            Var::from_tensor(&Tensor::from_vec((0..13).map(|k| k as f32 * 0.1 - 0.6).collect(), 13, &device).unwrap())
                .unwrap();
        let b2 = Var::from_tensor(&Tensor::from_vec(vec![0.2f32, -0.1, 0.0, 0.3, -0.4], 5, &device).unwrap()).unwrap();
        let run = |fused: bool| {
            let (x, w1, w2, b1, b2) = (x.as_tensor(), w1.as_tensor(), w2.as_tensor(), b1.as_tensor(), b2.as_tensor());
            let out = if fused {
                dense(&dense(x, w1, b1, true).unwrap(), w2, b2, false).unwrap()
            } else {
                let h = x.matmul(&w1.t().unwrap()).unwrap().broadcast_add(b1).unwrap().elu(1.0).unwrap();
                h.matmul(&w2.t().unwrap()).unwrap().broadcast_add(b2).unwrap()
            };
            let loss = out.sqr().unwrap().sum_all().unwrap();
            let grads = loss.backward().unwrap();
            let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let mut all = vec![flat(&out)];
            all.extend([x, w1, b1, w2, b2].map(|v| flat(grads.get(v).unwrap())));
            all
        };
        let (fused, candle) = (run(true), run(false));
        // Bit for bit: the same products and element-wise expressions in the same order.
        for (k, (a, b)) in fused.iter().zip(&candle).enumerate() {
            assert_eq!(a, b, "output/gradient {k} differs");
        }
        assert!(candle[0].iter().any(|v| *v < 0.0), "negative pre-activations exercised");
    }

    /// The column sums equal candle's `sum(0)` to the bit, on a matrix whose rows differ in scale
    /// by orders of magnitude (so another order of addition would round differently).
    #[test]
    fn column_sums_are_candles_sum_over_rows() {
        let device = Device::Cpu;
        let (rows, cols) = (385, 37);
        let v: Vec<f32> =
            (0..rows * cols).map(|k| ((k as f32) * 0.913).sin() * 10f32.powi((k % 9) as i32 - 4)).collect();
        let m = Tensor::from_vec(v, (rows, cols), &device).unwrap();
        let ours = column_sums(&m).unwrap().to_vec1::<f32>().unwrap();
        let candles = m.sum(0).unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(ours, candles);
        let matrix = m.to_vec2::<f32>().unwrap();
        let reversed: Vec<f32> = (0..cols).map(|j| matrix.iter().rev().map(|row| row[j]).sum()).collect();
        assert_ne!(ours, reversed, "the test would see another order of addition");
    }

    #[test]
    fn a_dense_layer_that_does_not_fit_is_refused() {
        let device = Device::Cpu;
        let x = Tensor::zeros((4, 3), candle_core::DType::F32, &device).unwrap();
        let w = Tensor::zeros((2, 5), candle_core::DType::F32, &device).unwrap();
        let b = Tensor::zeros(2, candle_core::DType::F32, &device).unwrap();
        let e = dense(&x, &w, &b, true).err().unwrap().to_string();
        assert!(e.contains("do not fit"), "{e}");
    }
}
