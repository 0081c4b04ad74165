//! `spac export POLICY --onnx OUT`: a policy's actor as an ONNX model ([`spac_export`]).

use anyhow::Context;
use spac_core::Bounds;
use spac_lab::eval::PolicyRef;

use crate::cli::ExportArgs;

/// Parses `LOW,HIGH` (every component) or `L1,L2,...:H1,H2,...` for an action of `dim`.
pub fn parse_bounds(text: &str, dim: usize) -> anyhow::Result<Bounds> {
    let floats = |s: &str| -> anyhow::Result<Vec<f32>> {
        s.split(',')
            .map(|v| {
                v.trim()
                    .parse::<f32>()
                    .with_context(|| format!("--action-bounds `{text}`: `{v}` is not a number"))
            })
            .collect()
    };
    let (low, high) = match text.split_once(':') {
        Some((l, h)) => (floats(l)?, floats(h)?),
        None => match floats(text)?[..] {
            [l, h] => (vec![l; dim], vec![h; dim]),
            _ => anyhow::bail!(
                "--action-bounds `{text}`: expected LOW,HIGH or L1,...,L{dim}:H1,...,H{dim}"
            ),
        },
    };
    Ok(Bounds { low, high })
}

/// Runs `spac export`.
pub fn export(a: &ExportArgs) -> anyhow::Result<()> {
    let policy: PolicyRef = a.policy.parse()?;
    let snap = policy.snapshot()?;
    let action_bounds = match &a.action_bounds {
        Some(t) => Some(parse_bounds(t, snap.action_dim())?),
        None => None,
    };
    let opts = spac_export::ExportOptions {
        action_bounds,
        doc: format!(
            "spac {} policy `{}` ({} v{}, {:?}): obs_0 [batch, {}] -> continuous_actions [batch, {}]",
            env!("CARGO_PKG_VERSION"),
            policy.label(),
            snap.game,
            snap.version.0,
            snap.kind,
            snap.obs_dim(),
            snap.action_dim()
        ),
    };
    let bytes = spac_export::onnx_bytes(&snap, &opts)
        .with_context(|| format!("cannot export {}", policy.label()))?;
    anyhow::ensure!(
        a.force || !a.onnx.exists(),
        "{} exists; pass --force to overwrite it",
        a.onnx.display()
    );
    spac_core::tensor_file::write_atomic(&a.onnx, &bytes)
        .with_context(|| format!("cannot write {}", a.onnx.display()))?;
    println!(
        "wrote {} ({} bytes): {} policy v{} of {}, obs_0 [batch, {}] -> continuous_actions [batch, {}]",
        a.onnx.display(),
        bytes.len(),
        snap.game,
        snap.version.0,
        policy.label(),
        snap.obs_dim(),
        snap.action_dim()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_parse_in_both_forms_and_bad_ones_say_why() {
        let b = parse_bounds("0,1", 3).unwrap();
        assert_eq!((b.low, b.high), (vec![0.0; 3], vec![1.0; 3]));
        let b = parse_bounds("-1,0:1,2", 2).unwrap();
        assert_eq!((b.low, b.high), (vec![-1.0, 0.0], vec![1.0, 2.0]));
        assert!(
            parse_bounds("0,x", 2)
                .unwrap_err()
                .to_string()
                .contains("`x` is not a number")
        );
        assert!(
            parse_bounds("0,1,2", 2)
                .unwrap_err()
                .to_string()
                .contains("expected LOW,HIGH")
        );
    }
}
