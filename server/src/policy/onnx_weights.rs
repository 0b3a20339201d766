//! Reading a bundle's weights back out of its ONNX graphs: the dense layers of every `Gemm`, in
//! the order the graph computes them. Training uses it to start from a bundle (an averaged one,
//! or one brought from elsewhere) rather than from a run's checkpoint.
//!
//! Only the layout [`super::onnx_writer`] writes (and `torch.onnx.export` writes for
//! `nn.Linear`) is read: `Gemm` with the weight `[out, in]` and `transB = 1`, the bias `[out]`,
//! both initializers, in `float_data` or little-endian `raw_data`. Anything else is an error that
//! names the node, never a guess.

use std::path::Path;

use prost::Message;
use tract_onnx::pb;

use super::onnx_writer::Dense;

/// The dense layers of the ONNX file at `path`, in the graph's node order.
pub fn dense_layers(path: &Path) -> anyhow::Result<Vec<Dense>> {
    let bytes = std::fs::read(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let model = pb::ModelProto::decode(bytes.as_slice())
        .map_err(|e| anyhow::anyhow!("{}: not an ONNX model: {e}", path.display()))?;
    let graph = model.graph.ok_or_else(|| anyhow::anyhow!("{}: the model has no graph", path.display()))?;
    let initializer = |name: &str| graph.initializer.iter().find(|t| t.name == name);
    let mut layers = Vec::new();
    for node in graph.node.iter().filter(|n| n.op_type == "Gemm") {
        let at = || format!("{}: Gemm `{}`", path.display(), node.name);
        let int_attribute =
            |name: &str, default: i64| node.attribute.iter().find(|a| a.name == name).map_or(default, |a| a.i);
        anyhow::ensure!(
            int_attribute("transB", 0) == 1 && int_attribute("transA", 0) == 0,
            "{}: only y = x Wᵀ + b (transA 0, transB 1) is read",
            at()
        );
        let float_attribute = |name: &str| node.attribute.iter().find(|a| a.name == name).map_or(1.0, |a| a.f);
        anyhow::ensure!(
            float_attribute("alpha") == 1.0 && float_attribute("beta") == 1.0,
            "{}: alpha and beta must be 1",
            at()
        );
        let [_, weight, bias] = node.input.as_slice() else {
            anyhow::bail!("{}: expected three inputs (x, weight, bias), found {}", at(), node.input.len());
        };
        let weight =
            initializer(weight).ok_or_else(|| anyhow::anyhow!("{}: weight `{weight}` is not an initializer", at()))?;
        let bias = initializer(bias).ok_or_else(|| anyhow::anyhow!("{}: bias `{bias}` is not an initializer", at()))?;
        let (outputs, inputs) = match weight.dims.as_slice() {
            [o, i] if *o > 0 && *i > 0 => (*o as usize, *i as usize),
            dims => anyhow::bail!("{}: weight of shape {dims:?}, expected [out, in]", at()),
        };
        anyhow::ensure!(bias.dims == [outputs as i64], "{}: bias of shape {:?}, expected [{outputs}]", at(), bias.dims);
        let weight = floats(weight).map_err(|e| anyhow::anyhow!("{}: weight: {e}", at()))?;
        let bias = floats(bias).map_err(|e| anyhow::anyhow!("{}: bias: {e}", at()))?;
        anyhow::ensure!(
            weight.len() == outputs * inputs && bias.len() == outputs,
            "{}: data do not fill the shapes",
            at()
        );
        anyhow::ensure!(weight.iter().chain(&bias).all(|v| v.is_finite()), "{}: non-finite weights", at());
        layers.push(Dense { inputs, outputs, weight, bias });
    }
    Ok(layers)
}

/// A float tensor's values, from either of the places ONNX may keep them.
fn floats(tensor: &pb::TensorProto) -> anyhow::Result<Vec<f32>> {
    anyhow::ensure!(
        tensor.data_type == pb::tensor_proto::DataType::Float as i32,
        "data type {} is not float",
        tensor.data_type
    );
    if !tensor.float_data.is_empty() {
        return Ok(tensor.float_data.clone());
    }
    anyhow::ensure!(tensor.raw_data.len().is_multiple_of(4), "raw data of {} bytes", tensor.raw_data.len());
    Ok(tensor.raw_data.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::onnx_writer::{HistoryOrder, Mlp, him_actor_graph, mlp_graph};
    use rand::SeedableRng;

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("fame-onnx-weights-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn the_writers_layers_read_back_exactly_in_graph_order() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let estimator = Mlp::random(&[12, 16, 35], &mut rng);
        let head = Mlp::random(&[4 + 35, 8, 3], &mut rng);
        let dir = scratch("graph-order");
        let path = dir.join("actor.onnx");
        std::fs::write(&path, him_actor_graph(&estimator, &head, 4, 3, HistoryOrder::NewestFirst, "test")).unwrap();
        let layers = dense_layers(&path).unwrap();
        let expected: Vec<Dense> = estimator.layers.iter().chain(&head.layers).cloned().collect();
        assert_eq!(layers, expected);

        let encoder = Mlp::random(&[21, 6, 8], &mut rng);
        std::fs::write(&path, mlp_graph(&encoder, "x", "z", "test")).unwrap();
        assert_eq!(dense_layers(&path).unwrap(), encoder.layers);
    }

    #[test]
    fn raw_little_endian_data_read_and_bad_files_named() {
        let tensor = pb::TensorProto {
            data_type: pb::tensor_proto::DataType::Float as i32,
            raw_data: [1.5f32, -2.0].iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        };
        assert_eq!(floats(&tensor).unwrap(), vec![1.5, -2.0]);
        let dir = scratch("bad-files");
        let path = dir.join("actor.onnx");
        std::fs::write(&path, b"not a model").unwrap();
        let e = dense_layers(&path).unwrap_err().to_string();
        assert!(e.contains("not an ONNX model"), "{e}");
        let e = dense_layers(&dir.join("missing.onnx")).unwrap_err().to_string();
        assert!(e.contains("missing.onnx"), "{e}");
    }
}
