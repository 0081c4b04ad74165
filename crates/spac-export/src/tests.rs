use prost::Message;
use spac_core::{PolicyVersion, Side};
use spac_env::GameKind;
use spac_model::{Algo, AlgoConfig, new_trainer};

use super::*;

fn snapshot(game: GameKind, algo: Algo) -> PolicySnapshot {
    let spec = game.spec();
    let t = new_trainer(algo, &spec, &AlgoConfig::default(), 3).unwrap();
    t.snapshot(Side::Zero, PolicyVersion(7)).unwrap()
}

fn dims(v: &onnx::ValueInfoProto) -> Vec<String> {
    let Some(onnx::type_proto::Value::TensorType(t)) =
        v.r#type.as_ref().and_then(|t| t.value.clone())
    else {
        panic!("not a tensor")
    };
    t.shape
        .unwrap()
        .dim
        .iter()
        .map(|d| match &d.value {
            Some(onnx::tensor_shape_proto::dimension::Value::DimValue(v)) => v.to_string(),
            Some(onnx::tensor_shape_proto::dimension::Value::DimParam(p)) => p.clone(),
            None => "?".into(),
        })
        .collect()
}

#[test]
fn every_game_exports_with_ml_agents_names_and_shapes() {
    for game in &GameKind::ALL {
        for algo in [Algo::SpacDdpg, Algo::SpacPpo] {
            let s = snapshot(*game, algo);
            let bytes = onnx_bytes(&s, &ExportOptions::default()).unwrap();
            let m = onnx::ModelProto::decode(&bytes[..]).unwrap();
            assert_eq!(
                (m.ir_version, m.opset_import[0].version),
                (IR_VERSION, OPSET)
            );
            let g = m.graph.unwrap();
            assert_eq!(g.input.len(), 1);
            assert_eq!(g.input[0].name, "obs_0");
            assert_eq!(
                dims(&g.input[0]),
                ["batch".to_string(), s.obs_dim().to_string()]
            );
            let outs: Vec<&str> = g.output.iter().map(|o| o.name.as_str()).collect();
            assert_eq!(
                outs,
                [
                    "version_number",
                    "memory_size",
                    "continuous_actions",
                    "continuous_action_output_shape",
                    "deterministic_continuous_actions"
                ]
            );
            assert_eq!(
                dims(&g.output[2]),
                ["batch".to_string(), s.action_dim().to_string()]
            );
            assert_eq!(g.initializer.len(), 2 * s.layers.len());
            // Every node input is the graph input, an initializer or an earlier node's output.
            let mut known: Vec<String> = g.initializer.iter().map(|t| t.name.clone()).collect();
            known.push("obs_0".into());
            for n in &g.node {
                for i in &n.input {
                    assert!(
                        known.contains(i),
                        "{game:?}: `{}` reads unknown `{i}`",
                        n.name
                    );
                }
                known.extend(n.output.iter().cloned());
            }
            for o in &outs {
                assert!(
                    known.iter().any(|k| k == o),
                    "output `{o}` is never produced"
                );
            }
            assert!(
                !g.node.iter().any(|n| n.op_type == "Mul"),
                "[-1, 1] needs no mapping"
            );
        }
    }
}

#[test]
fn environment_bounds_add_the_affine_map_and_bad_bounds_are_refused() {
    let s = snapshot(GameKind::Push, Algo::SpacDdpg);
    let d = s.action_dim();
    let opts = ExportOptions {
        action_bounds: Some(Bounds {
            low: vec![0.0; d],
            high: vec![1.0; d],
        }),
        doc: "test".into(),
    };
    let m = onnx_model(&s, &opts).unwrap();
    let g = m.graph.unwrap();
    let scale = g
        .initializer
        .iter()
        .find(|t| t.name == "action.scale")
        .unwrap();
    assert_eq!(scale.raw_data, 0.5f32.to_le_bytes().repeat(d));
    assert!(g.node.iter().any(|n| n.op_type == "Mul"));
    let bad = |low: Vec<f32>, high: Vec<f32>| {
        onnx_model(
            &s,
            &ExportOptions {
                action_bounds: Some(Bounds { low, high }),
                doc: String::new(),
            },
        )
        .unwrap_err()
        .to_string()
    };
    assert!(bad(vec![0.0], vec![1.0]).contains(&format!("1/1 values for an action of {d}")));
    assert!(bad(vec![0.0; d], vec![f32::INFINITY; d]).contains("element 0"));
    let mut broken = s.clone();
    broken.layers.pop();
    assert!(matches!(
        onnx_model(&broken, &ExportOptions::default()),
        Err(ExportError::Policy(_))
    ));
}
