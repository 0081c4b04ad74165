//! Round trips and rejections of DDPG training-state files.

use super::*;
use crate::DdpgConfig;
use crate::checkpoint::actor_from_snapshot;
use crate::nets::matrix;
use crate::nets::to_vec;
use crate::replay::{ReplayBuffer, Transition};
use candle_core::Device;
use spac_core::PolicySnapshot;
use spac_env::GameKind;

pub(crate) fn trained(seed: u64) -> Ddpg {
    let spec = GameKind::Push.spec();
    let mut rb = ReplayBuffer::new(&spec, 64).unwrap();
    for k in 0..64 {
        let v = |n: usize| {
            (0..n)
                .map(|i| ((k + i) % 7) as f32 * 0.1)
                .collect::<Vec<f32>>()
        };
        let (o, e, a, r) = (v(8), v(12), v(4), v(2));
        rb.push(&Transition {
            obs: &o,
            extra: &e,
            actions: &a,
            rewards: &r,
            next_obs: &o,
            next_extra: &e,
            terminated: false,
        })
        .unwrap();
    }
    let mut d = Ddpg::new(
        &spec,
        DdpgConfig {
            batch_size: 16,
            ..DdpgConfig::default()
        },
        seed,
    )
    .unwrap();
    for _ in 0..5 {
        d.update(0, &rb).unwrap();
        d.update(1, &rb).unwrap();
    }
    d
}

fn actions(d: &Ddpg, side: usize) -> Vec<f32> {
    let obs: Vec<f32> = (0..12).map(|i| i as f32 * 0.1 - 0.5).collect();
    let mut out = vec![0.0; 6];
    d.act(side, &obs, &mut out).unwrap();
    out
}

fn q(d: &Ddpg, side: usize) -> Vec<f32> {
    let x = matrix(
        &vec![0.2; d.side(side).critic.input_dim()],
        d.side(side).critic.input_dim(),
        &Device::Cpu,
    )
    .unwrap();
    to_vec(&d.side(side).target_critic.forward(&x).unwrap()).unwrap()
}

#[test]
fn training_state_round_trips_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let a = trained(1);
    save_ddpg(&a, dir.path()).unwrap();
    let mut b = Ddpg::new(a.spec(), a.config().clone(), 99).unwrap();
    assert_ne!(actions(&a, 0), actions(&b, 0));
    load_ddpg(&mut b, dir.path()).unwrap();
    for side in 0..2 {
        assert_eq!(
            actions(&a, side),
            actions(&b, side),
            "side {side} acts differently after loading"
        );
        assert_eq!(
            q(&a, side),
            q(&b, side),
            "side {side}'s target critic differs"
        );
        assert_eq!(b.side(side).updates, 5);
        assert_eq!(b.side(side).critic_opt.steps(), 5);
        assert_eq!(
            to_vec(&b.side(side).actor_opt.moments().1[0]).unwrap(),
            to_vec(&a.side(side).actor_opt.moments().1[0]).unwrap()
        );
    }
    // The policy-only snapshot rebuilds the same actor.
    let snap = PolicySnapshot::load(&dir.path().join("policy1.safetensors")).unwrap();
    let actor = actor_from_snapshot(&snap, 4, 2).unwrap();
    let obs = matrix(&[0.1, 0.2, -0.3, 0.4], 4, &Device::Cpu).unwrap();
    let want = to_vec(&a.side(1).actor.forward(&obs).unwrap()).unwrap();
    assert_eq!(to_vec(&actor.forward(&obs).unwrap()).unwrap(), want);
    assert!(
        actor_from_snapshot(&snap, 13, 2)
            .unwrap_err()
            .to_string()
            .contains("needs 13 -> 2")
    );
}

#[test]
fn corrupt_or_mismatched_checkpoints_are_rejected_and_change_nothing() {
    let dir = tempfile::tempdir().unwrap();
    save_ddpg(&trained(1), dir.path()).unwrap();
    // Another architecture.
    let spec = GameKind::Push.spec();
    let mut wide = Ddpg::new(
        &spec,
        DdpgConfig {
            critic_hidden: vec![32, 32],
            ..DdpgConfig::default()
        },
        3,
    )
    .unwrap();
    let before = q(&wide, 0);
    let err = load_ddpg(&mut wide, dir.path()).unwrap_err().to_string();
    assert!(
        err.contains("shape") && err.contains("side0.safetensors"),
        "{err}"
    );
    assert_eq!(q(&wide, 0), before, "a failed load changed the networks");
    // Another critic input (a different critic input size).
    let mut local = Ddpg::new(
        &spec,
        DdpgConfig {
            critic_input: crate::CriticInput::Local,
            ..DdpgConfig::default()
        },
        3,
    )
    .unwrap();
    assert!(load_ddpg(&mut local, dir.path()).is_err());
    // Another game.
    let mut pong = Ddpg::new(&GameKind::Pong.spec(), DdpgConfig::default(), 3).unwrap();
    assert!(
        load_ddpg(&mut pong, dir.path())
            .unwrap_err()
            .to_string()
            .contains("game `push`")
    );
    // A truncated file.
    let p = dir.path().join("side0.safetensors");
    let mut bytes = std::fs::read(&p).unwrap();
    let n = bytes.len();
    bytes.truncate(n - 10);
    std::fs::write(&p, &bytes).unwrap();
    let mut d = trained(2);
    let err = load_ddpg(&mut d, dir.path()).unwrap_err().to_string();
    assert!(err.contains("not a valid safetensors"), "{err}");
    // A missing file.
    std::fs::remove_file(&p).unwrap();
    assert!(matches!(
        load_ddpg(&mut d, dir.path()),
        Err(ModelError::Io { .. })
    ));
}
