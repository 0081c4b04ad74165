//! The environment protocol (`proto/spac/v1/env.proto`): [`v1::EnvSpec`] to and from
//! [`EnvSpec`] (validated), and [`v1::Tensor`]s to and from flat f32 buffers (shape and byte
//! length checked, NaN and infinities refused, the tensor named in every error).

use bytes::Bytes;
use spac_core::{AgentSpec, Bounds, EnvSpec};

use crate::{ProtoError, v1};

/// The environment protocol version this build speaks.
pub const ENV_PROTOCOL_VERSION: u32 = v1::EnvProtocol::V1 as u32;

/// A tensor of `shape` holding `values` (row-major).
pub fn tensor(shape: &[usize], values: &[f32]) -> v1::Tensor {
    debug_assert_eq!(shape.iter().product::<usize>(), values.len());
    let mut out = Vec::with_capacity(values.len() * 4);
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
    v1::Tensor {
        shape: shape.iter().map(|&d| d as u32).collect(),
        data: Bytes::from(out),
    }
}

/// Decodes `t` into `out` after checking that its shape is `shape`, its byte length matches and
/// every value is finite. `what` names the tensor in the error.
pub fn read_tensor(
    t: &v1::Tensor,
    what: &dyn Fn() -> String,
    shape: &[usize],
    out: &mut [f32],
) -> Result<(), ProtoError> {
    let err = |why: String| ProtoError::Tensor { what: what(), why };
    if t.shape.len() != shape.len() || t.shape.iter().zip(shape).any(|(&a, &b)| a as usize != b) {
        return Err(err(format!("shape {:?}, expected {shape:?}", t.shape)));
    }
    let n: usize = shape.iter().product();
    if t.data.len() != 4 * n {
        return Err(err(format!(
            "{} bytes, but shape {shape:?} needs {}",
            t.data.len(),
            4 * n
        )));
    }
    if out.len() != n {
        return Err(err(format!("{n} values for a buffer of {}", out.len())));
    }
    for (i, (o, c)) in out.iter_mut().zip(t.data.chunks_exact(4)).enumerate() {
        let v = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        if !v.is_finite() {
            let at = unravel(i, shape);
            return Err(err(format!("non-finite value {v} at index {at:?}")));
        }
        *o = v;
    }
    Ok(())
}

fn unravel(mut i: usize, shape: &[usize]) -> Vec<usize> {
    let mut at = vec![0; shape.len()];
    for (a, &d) in at.iter_mut().zip(shape).rev() {
        *a = i % d.max(1);
        i /= d.max(1);
    }
    at
}

fn bounds_from_wire(t: &v1::TensorSpec) -> Bounds {
    Bounds {
        low: t.low.clone(),
        high: t.high.clone(),
    }
}

fn dim(t: Option<&v1::TensorSpec>, agent: &str, what: &str) -> Result<usize, ProtoError> {
    match t.map(|t| &t.shape[..]) {
        Some([d]) => Ok(*d as usize),
        Some(s) => Err(ProtoError::EnvSpec(format!(
            "agent `{agent}`: {what} of shape {s:?}; this protocol version takes one dimension"
        ))),
        None => Err(ProtoError::EnvSpec(format!(
            "agent `{agent}`: no {what} spec"
        ))),
    }
}

/// The spec a server sent, validated ([`EnvSpec::validate`]).
pub fn spec_from_wire(m: &v1::EnvSpec) -> Result<EnvSpec, ProtoError> {
    let mut agents = Vec::with_capacity(m.agents.len());
    for a in &m.agents {
        let (obs, act) = (a.observation.as_ref(), a.action.as_ref());
        agents.push(AgentSpec {
            name: a.name.clone(),
            side: a.side as usize,
            seat: a.seat as usize,
            obs_dim: dim(obs, &a.name, "observation")?,
            obs_bounds: obs.map(bounds_from_wire).unwrap_or_default(),
            action_dim: dim(act, &a.name, "action")?,
            action_bounds: act.map(bounds_from_wire).unwrap_or_default(),
        });
    }
    let spec = EnvSpec {
        name: m.name.clone(),
        agents,
        state_dim: m.state_dim as usize,
        max_steps: m.max_steps,
        return_bounds: [m.return_low, m.return_high],
        mirrored: m.mirrored,
        events: m.events.clone(),
    };
    spec.validate().map_err(ProtoError::EnvSpec)?;
    Ok(spec)
}

/// `spec` as its message (what a server written in Rust sends).
pub fn spec_to_wire(spec: &EnvSpec) -> v1::EnvSpec {
    let ts = |d: usize, b: &Bounds| v1::TensorSpec {
        shape: vec![d as u32],
        low: b.low.clone(),
        high: b.high.clone(),
    };
    v1::EnvSpec {
        name: spec.name.clone(),
        agents: spec
            .agents
            .iter()
            .map(|a| v1::AgentSpec {
                name: a.name.clone(),
                side: a.side as u32,
                seat: a.seat as u32,
                observation: Some(ts(a.obs_dim, &a.obs_bounds)),
                action: Some(ts(a.action_dim, &a.action_bounds)),
            })
            .collect(),
        state_dim: spec.state_dim as u32,
        max_steps: spec.max_steps,
        return_low: spec.return_bounds[0],
        return_high: spec.return_bounds[1],
        mirrored: spec.mirrored,
        events: spec.events.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> EnvSpec {
        let agent = |name: &str, side, obs| AgentSpec {
            name: name.into(),
            side,
            seat: 0,
            obs_dim: obs,
            obs_bounds: Bounds::default(),
            action_dim: 5,
            action_bounds: Bounds {
                low: vec![0.0; 5],
                high: vec![1.0; 5],
            },
        };
        EnvSpec {
            name: "mpe2.simple_push_v3:parallel_env".into(),
            agents: vec![agent("adversary_0", 0, 8), agent("agent_0", 1, 19)],
            state_dim: 27,
            max_steps: 25,
            return_bounds: [-1e3, 1e3],
            mirrored: false,
            events: vec![],
        }
    }

    #[test]
    fn specs_round_trip_and_bad_ones_are_refused() {
        let s = spec();
        assert_eq!(spec_from_wire(&spec_to_wire(&s)).unwrap(), s);
        let mut w = spec_to_wire(&s);
        w.agents[1].observation.as_mut().unwrap().shape = vec![4, 4];
        let e = spec_from_wire(&w).unwrap_err().to_string();
        assert!(
            e.contains("agent `agent_0`") && e.contains("one dimension"),
            "{e}"
        );
        let mut w = spec_to_wire(&s);
        w.agents[0].action = None;
        assert!(
            spec_from_wire(&w)
                .unwrap_err()
                .to_string()
                .contains("no action spec")
        );
        let mut w = spec_to_wire(&s);
        w.agents[1].side = 0;
        w.agents[1].seat = 0;
        assert!(
            spec_from_wire(&w)
                .unwrap_err()
                .to_string()
                .contains("seat 0")
        );
    }

    #[test]
    fn tensors_round_trip_and_bad_ones_are_named() {
        let vals = [1.0, -2.5, 3.0, 0.0, 5.0, 6.0];
        let t = tensor(&[2, 3], &vals);
        let mut out = [0.0; 6];
        let name = || "agent `b`'s observations".to_string();
        read_tensor(&t, &name, &[2, 3], &mut out).unwrap();
        assert_eq!(out, vals);
        let e = read_tensor(&t, &name, &[3, 2], &mut out)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("agent `b`'s observations: shape [2, 3]"),
            "{e}"
        );
        let mut short = t.clone();
        short.data = short.data.slice(..20);
        let e = read_tensor(&short, &name, &[2, 3], &mut out)
            .unwrap_err()
            .to_string();
        assert!(e.contains("20 bytes"), "{e}");
        let bad = tensor(&[2, 3], &[1.0, 2.0, 3.0, 4.0, f32::NAN, 6.0]);
        let e = read_tensor(&bad, &name, &[2, 3], &mut out)
            .unwrap_err()
            .to_string();
        assert!(e.contains("non-finite value NaN at index [1, 1]"), "{e}");
    }
}
