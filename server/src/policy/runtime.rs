//! ONNX inference with tract: one network, its input and outputs checked at load time.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use tract_onnx::prelude::*;

use super::BundleError;

/// A loaded, optimised network with one `[1, n]` float input and named `[1, m]` float outputs.
pub struct OnnxNet {
    path: PathBuf,
    plan: Arc<TypedRunnableModel>,
    state: TypedSimpleState,
    /// Numbers in the `[1, n]` input.
    pub input_size: usize,
    /// Numbers in each `[1, m]` output, in the order asked for at load time.
    pub output_sizes: Vec<usize>,
}

impl std::fmt::Debug for OnnxNet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxNet")
            .field("path", &self.path)
            .field("input_size", &self.input_size)
            .field("output_sizes", &self.output_sizes)
            .finish()
    }
}

impl Clone for OnnxNet {
    fn clone(&self) -> Self {
        OnnxNet {
            path: self.path.clone(),
            state: self.plan.spawn().expect("a plan that ran once spawns again"),
            plan: self.plan.clone(),
            input_size: self.input_size,
            output_sizes: self.output_sizes.clone(),
        }
    }
}

impl OnnxNet {
    /// Loads `path`, expecting input `input_name` of `[1, input_size]` and the named outputs,
    /// each `[1, m]` with `m` from `output_sizes` when given.
    pub fn load(
        path: &Path,
        input_name: &str,
        input_size: usize,
        outputs: &[(&str, Option<usize>)],
    ) -> Result<OnnxNet, BundleError> {
        let err = |what: String| BundleError::Graph { path: path.display().to_string(), what };
        if !path.is_file() {
            return Err(BundleError::MissingFile(path.display().to_string()));
        }
        let mut model =
            tract_onnx::onnx().model_for_path(path).map_err(|e| err(format!("not a readable ONNX model: {e}")))?;
        let inputs: Vec<String> = model
            .input_outlets()
            .map_err(|e| err(e.to_string()))?
            .iter()
            .map(|o| model.node(o.node).name.clone())
            .collect();
        if inputs != [input_name] {
            return Err(err(format!("has inputs {inputs:?}, the manifest expects one named `{input_name}`")));
        }
        let outlets = outputs
            .iter()
            .map(|(name, _)| model.find_outlet_label(name).ok_or_else(|| err(format!("has no output named `{name}`"))))
            .collect::<Result<Vec<_>, _>>()?;
        model.select_output_outlets(&outlets).map_err(|e| err(e.to_string()))?;
        model = model.with_input_fact(0, f32::fact([1, input_size]).into()).map_err(|e| err(e.to_string()))?;
        let typed = model.into_optimized().map_err(|e| err(format!("does not take a [1, {input_size}] input: {e}")))?;
        let mut output_sizes = Vec::new();
        for (k, (name, expected)) in outputs.iter().enumerate() {
            let fact = typed.output_fact(k).map_err(|e| err(e.to_string()))?;
            let shape: Vec<usize> = fact.shape.as_concrete().map(|s| s.to_vec()).unwrap_or_default();
            let size = match shape.as_slice() {
                [1, m] => *m,
                other => {
                    return Err(err(format!("output `{name}` has shape {other:?}, expected [1, m]")));
                }
            };
            if let Some(e) = expected
                && *e != size
            {
                return Err(err(format!("output `{name}` has {size} values, the manifest implies {e}")));
            }
            output_sizes.push(size);
        }
        let plan = typed.into_runnable().map_err(|e| err(e.to_string()))?;
        let state = plan.spawn().map_err(|e| err(e.to_string()))?;
        Ok(OnnxNet { path: path.to_path_buf(), plan, state, input_size, output_sizes })
    }

    /// Runs the network; writes each output into `outputs` (sized like `output_sizes`).
    pub fn run_into(&mut self, input: &[f32], outputs: &mut [&mut [f32]]) -> Result<(), BundleError> {
        if input.len() != self.input_size {
            return Err(BundleError::Runtime(format!(
                "input has {} values, expected {}",
                input.len(),
                self.input_size
            )));
        }
        let tensor =
            Tensor::from_shape(&[1, self.input_size], input).map_err(|e| BundleError::Runtime(e.to_string()))?;
        let result = self
            .state
            .run(tvec!(tensor.into()))
            .map_err(|e| BundleError::Runtime(format!("{}: {e}", self.path.display())))?;
        for (out, value) in outputs.iter_mut().zip(result.iter()) {
            let view = value.to_plain_array_view::<f32>().map_err(|e| BundleError::Runtime(e.to_string()))?;
            let data = view.as_slice().ok_or_else(|| BundleError::Runtime("non-contiguous output".into()))?;
            out.copy_from_slice(&data[..out.len()]);
        }
        Ok(())
    }

    /// Runs and returns owned outputs (tests and tools).
    pub fn run(&mut self, input: &[f32]) -> Result<Vec<Vec<f32>>, BundleError> {
        let mut outs: Vec<Vec<f32>> = self.output_sizes.iter().map(|&n| vec![0.0; n]).collect();
        let mut views: Vec<&mut [f32]> = outs.iter_mut().map(|v| v.as_mut_slice()).collect();
        self.run_into(input, &mut views)?;
        Ok(outs)
    }
}
