//! # spac-export: policies out of spac, as ONNX
//!
//! A trained policy should run where spac does not: in a Unity game through Sentis, in a C++
//! engine through onnxruntime, in a browser. [`onnx_model`] turns a policy snapshot's actor
//! ([`spac_core::PolicySnapshot`]: an MLP, `tanh` on the output) into an ONNX model of
//! observation → action, the action mapped from spac's [-1, 1] onto the environment's own
//! bounds when they are given.
//!
//! Names follow what Unity ML-Agents' exporter writes and its Sentis importer reads: input
//! `obs_0` (`[batch, obs_dim]`), outputs `continuous_actions` and
//! `deterministic_continuous_actions` (`[batch, action_dim]`; both the policy's deterministic
//! action, the mean for a Gaussian policy) and the constants `version_number` (3, ML-Agents
//! 2.0's model format), `memory_size` (0: no recurrent memory) and
//! `continuous_action_output_shape` (`action_dim`). The graph uses opset 13 operators only
//! (`MatMul`, `Add`, `Relu`, `Tanh`, `Mul`, `Identity`, `Constant`).
//!
//! The ONNX schema subset the crate writes is its own `proto/onnx.proto` (the format's field
//! numbers), compiled by protox at build time.

use prost::Message;
use spac_core::{Bounds, PolicySnapshot};

/// Generated messages of the ONNX schema subset.
#[allow(missing_docs, unreachable_pub, clippy::all, clippy::pedantic)]
pub mod onnx {
    include!(concat!(env!("OUT_DIR"), "/onnx.rs"));
}

/// The ONNX opset the graph is written against.
pub const OPSET: i64 = 13;
/// The ONNX IR version written (ONNX 1.8, read by every onnxruntime since 1.6).
pub const IR_VERSION: i64 = 7;
/// ML-Agents' model format number for 2.0 models (`version_number`).
pub const MLAGENTS_VERSION: f32 = 3.0;

/// Why a policy could not be exported.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ExportError {
    /// The snapshot is inconsistent (its own check failed).
    #[error("the policy cannot be exported: {0}")]
    Policy(String),
    /// Action bounds that do not fit the policy.
    #[error("action bounds: {0}")]
    Bounds(String),
}

/// What to write besides the network.
#[derive(Debug, Clone, Default)]
pub struct ExportOptions {
    /// The environment's action bounds (`None` or both empty: spac's [-1, 1], no mapping).
    pub action_bounds: Option<Bounds>,
    /// Free text stored as the model's `doc_string` (where the policy came from).
    pub doc: String,
}

fn dim(value: i64) -> onnx::tensor_shape_proto::Dimension {
    onnx::tensor_shape_proto::Dimension {
        value: Some(onnx::tensor_shape_proto::dimension::Value::DimValue(value)),
    }
}

fn batch() -> onnx::tensor_shape_proto::Dimension {
    onnx::tensor_shape_proto::Dimension {
        value: Some(onnx::tensor_shape_proto::dimension::Value::DimParam(
            "batch".into(),
        )),
    }
}

fn value_info(name: &str, dims: Vec<onnx::tensor_shape_proto::Dimension>) -> onnx::ValueInfoProto {
    onnx::ValueInfoProto {
        name: name.into(),
        r#type: Some(onnx::TypeProto {
            value: Some(onnx::type_proto::Value::TensorType(
                onnx::type_proto::Tensor {
                    elem_type: onnx::tensor_proto::DataType::Float as i32,
                    shape: Some(onnx::TensorShapeProto { dim: dims }),
                },
            )),
        }),
        doc_string: String::new(),
    }
}

fn float_tensor(name: &str, dims: &[usize], values: &[f32]) -> onnx::TensorProto {
    let mut raw = Vec::with_capacity(values.len() * 4);
    for v in values {
        raw.extend_from_slice(&v.to_le_bytes());
    }
    onnx::TensorProto {
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: onnx::tensor_proto::DataType::Float as i32,
        float_data: Vec::new(),
        name: name.into(),
        raw_data: raw,
    }
}

fn node(op: &str, inputs: &[&str], output: &str) -> onnx::NodeProto {
    onnx::NodeProto {
        input: inputs.iter().map(|s| (*s).to_string()).collect(),
        output: vec![output.into()],
        name: format!("{op}_{output}"),
        op_type: op.into(),
        ..Default::default()
    }
}

fn constant(output: &str, value: f32) -> onnx::NodeProto {
    let mut n = node("Constant", &[], output);
    n.attribute.push(onnx::AttributeProto {
        name: "value".into(),
        t: Some(float_tensor(output, &[1], &[value])),
        r#type: onnx::attribute_proto::AttributeType::Tensor as i32,
        ..Default::default()
    });
    n
}

/// Per-component scale and offset of an affine map.
type Affine = (Vec<f32>, Vec<f32>);

/// The scale and offset mapping [-1, 1] onto `b`, or `None` when `b` is [-1, 1] itself.
fn affine(b: &Bounds, action_dim: usize) -> Result<Option<Affine>, ExportError> {
    if b.is_unbounded() {
        return Ok(None);
    }
    if b.low.len() != action_dim || b.high.len() != action_dim {
        return Err(ExportError::Bounds(format!(
            "{}/{} values for an action of {action_dim}",
            b.low.len(),
            b.high.len()
        )));
    }
    if let Some(i) = (0..action_dim)
        .find(|&i| !(b.low[i].is_finite() && b.high[i].is_finite() && b.low[i] <= b.high[i]))
    {
        return Err(ExportError::Bounds(format!(
            "element {i}: [{}, {}] is not a finite interval",
            b.low[i], b.high[i]
        )));
    }
    if b.low.iter().all(|l| *l == -1.0) && b.high.iter().all(|h| *h == 1.0) {
        return Ok(None);
    }
    let scale = b
        .low
        .iter()
        .zip(&b.high)
        .map(|(l, h)| (h - l) / 2.0)
        .collect();
    let offset = b
        .low
        .iter()
        .zip(&b.high)
        .map(|(l, h)| (h + l) / 2.0)
        .collect();
    Ok(Some((scale, offset)))
}

/// The ONNX model (`ModelProto`) of `snapshot`'s actor.
pub fn onnx_model(
    snapshot: &PolicySnapshot,
    opts: &ExportOptions,
) -> Result<onnx::ModelProto, ExportError> {
    snapshot
        .validate("<export>")
        .map_err(|e| ExportError::Policy(e.to_string()))?;
    let (obs_dim, action_dim) = (snapshot.obs_dim(), snapshot.action_dim());
    let hidden = match snapshot.activation.as_str() {
        "relu" => "Relu",
        "tanh" => "Tanh",
        other => {
            return Err(ExportError::Policy(format!(
                "hidden activation `{other}` has no ONNX operator here"
            )));
        }
    };
    let mut nodes = Vec::new();
    let mut inits = Vec::new();
    let mut x = "obs_0".to_string();
    let last = snapshot.layers.len() - 1;
    for (k, ((w, b), io)) in snapshot
        .layers
        .iter()
        .zip(snapshot.sizes.windows(2))
        .enumerate()
    {
        let (wn, bn) = (format!("layer{k}.weight"), format!("layer{k}.bias"));
        inits.push(float_tensor(&wn, &[io[0], io[1]], w));
        inits.push(float_tensor(&bn, &[io[1]], b));
        let (mm, pre, act) = (
            format!("layer{k}.matmul"),
            format!("layer{k}.pre"),
            format!("layer{k}.out"),
        );
        nodes.push(node("MatMul", &[&x, &wn], &mm));
        nodes.push(node("Add", &[&mm, &bn], &pre));
        nodes.push(node(if k == last { "Tanh" } else { hidden }, &[&pre], &act));
        x = act;
    }
    let bounds = opts.action_bounds.clone().unwrap_or_default();
    if let Some((scale, offset)) = affine(&bounds, action_dim)? {
        inits.push(float_tensor("action.scale", &[action_dim], &scale));
        inits.push(float_tensor("action.offset", &[action_dim], &offset));
        nodes.push(node("Mul", &[&x, "action.scale"], "action.scaled"));
        nodes.push(node(
            "Add",
            &["action.scaled", "action.offset"],
            "action.env",
        ));
        x = "action.env".into();
    }
    nodes.push(node("Identity", &[&x], "continuous_actions"));
    nodes.push(node("Identity", &[&x], "deterministic_continuous_actions"));
    nodes.push(constant("version_number", MLAGENTS_VERSION));
    nodes.push(constant("memory_size", 0.0));
    nodes.push(constant(
        "continuous_action_output_shape",
        action_dim as f32,
    ));
    let actions = || vec![batch(), dim(action_dim as i64)];
    let graph = onnx::GraphProto {
        node: nodes,
        name: format!("spac_{}_policy", snapshot.game),
        initializer: inits,
        doc_string: String::new(),
        input: vec![value_info("obs_0", vec![batch(), dim(obs_dim as i64)])],
        output: vec![
            value_info("version_number", vec![dim(1)]),
            value_info("memory_size", vec![dim(1)]),
            value_info("continuous_actions", actions()),
            value_info("continuous_action_output_shape", vec![dim(1)]),
            value_info("deterministic_continuous_actions", actions()),
        ],
    };
    let meta = |k: &str, v: String| onnx::StringStringEntryProto {
        key: k.into(),
        value: v,
    };
    Ok(onnx::ModelProto {
        ir_version: IR_VERSION,
        producer_name: "spac".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        domain: String::new(),
        model_version: snapshot.version.0 as i64,
        doc_string: opts.doc.clone(),
        graph: Some(graph),
        opset_import: vec![onnx::OperatorSetIdProto {
            domain: String::new(),
            version: OPSET,
        }],
        metadata_props: vec![
            meta("spac.game", snapshot.game.clone()),
            meta("spac.policy_version", snapshot.version.0.to_string()),
            meta("spac.kind", format!("{:?}", snapshot.kind).to_lowercase()),
        ],
    })
}

/// [`onnx_model`] encoded: the bytes of a `.onnx` file.
pub fn onnx_bytes(snapshot: &PolicySnapshot, opts: &ExportOptions) -> Result<Vec<u8>, ExportError> {
    Ok(onnx_model(snapshot, opts)?.encode_to_vec())
}

#[cfg(test)]
mod tests;
