//! Tests of tennis: physics invariants, rules, mirroring, determinism, scripted play.

use super::*;
use crate::games::testing;
use crate::head_to_head;

fn game() -> Tennis {
    Tennis::new(TennisConfig::default())
}

/// No over-net shaping: rewards are exactly the point's ±1.
fn quiet() -> Tennis {
    Tennis::new(TennisConfig {
        over_net_reward: 0.0,
        ..TennisConfig::default()
    })
}

/// Both rackets still on the ground at the baselines, out of the ball's way.
fn park(g: &mut Tennis) {
    g.set_racket(0, Vector::new(-2.0, 0.2), Vector::ZERO, 0.0);
    g.set_racket(1, Vector::new(2.0, 0.2), Vector::ZERO, 0.0);
}

/// Steps with idle actions until the point ends (at most `limit` steps): summed rewards and
/// events, the last status, and the ball after every step.
fn play_out(g: &mut Tennis, limit: usize) -> ([f32; 2], Events, Status, Vec<(Vector, Vector)>) {
    let (mut total, mut events, mut trail) = ([0.0; 2], Events::default(), Vec::new());
    let mut status = Status::default();
    for _ in 0..limit {
        let s = g.step(&[0.0; 6]).unwrap();
        total[0] += s.rewards[0];
        total[1] += s.rewards[1];
        events += s.events;
        trail.push(g.ball());
        status = Status {
            terminated: s.terminated,
            truncated: s.truncated,
        };
        if status.done() {
            break;
        }
    }
    (total, events, status, trail)
}

#[test]
fn ball_never_passes_through_the_net() {
    // Fired from the left at the net below its top (0.35), from slow to faster than the net
    // and ball together are thick per step (0.15 m / 0.02 s = 7.5 m/s): CCD must hold.
    for speed in [4.0, 10.0, 25.0] {
        let mut g = quiet();
        park(&mut g);
        g.set_ball(Vector::new(-0.5, 0.3), Vector::new(speed, 0.0));
        let (_, events, status, trail) = play_out(&mut g, 200);
        assert!(status.terminated, "speed {speed}: {status:?}");
        assert!(events.wall_bounces >= 1, "speed {speed}: {events:?}");
        let limit = -(0.025 + 0.05) + 0.01;
        assert!(
            trail.iter().all(|(p, _)| p.x < limit),
            "speed {speed}: the ball got through: {trail:?}"
        );
        let bounced = trail.iter().position(|(_, v)| v.x < 0.0).unwrap();
        assert!(
            trail[bounced].1.x < -0.7 * speed,
            "speed {speed}: {:?}",
            trail[bounced]
        );
    }
}

#[test]
fn rackets_stay_in_their_halves_and_above_ground() {
    use rand::Rng;
    let mut g = game();
    let (near, far) = g.x_range();
    assert!(
        near > 0.025 + 0.204 + 0.1,
        "the gap to the net must be wider than the ball: {near}"
    );
    let mut rng = Pcg64Mcg::seed_from_u64(8);
    let (mut highest, mut rewards) = (0.0f32, [0.0; 2]);
    for t in 0..4000 {
        let a: [f32; 6] = std::array::from_fn(|_| rng.random_range(-1.0..=1.0));
        let info = g.step_into(&a, &mut rewards).unwrap();
        for side in 0..2 {
            let (p, _, angle) = g.racket(side);
            let own = sign(side) * p.x;
            assert!(
                own >= -far - 1e-5 && own <= -near + 1e-5,
                "step {t}: racket {side} at {p:?}"
            );
            assert!(
                p.y >= 0.2 - 1e-6,
                "step {t}: racket {side} below ground: {p:?}"
            );
            assert!(angle.abs() <= 1.2 + 1e-6, "step {t}: angle {angle}");
            // Rapier's body follows the game's racket state.
            let b = g.world.body(g.bodies[side]);
            assert!(
                (b.translation() - p).length() < 1e-4,
                "step {t}: {:?} vs {p:?}",
                b.translation()
            );
            highest = highest.max(p.y);
        }
        if info.status.done() {
            g.reset(t);
        }
    }
    assert!(highest > 0.5, "random actions never jumped: {highest}");
}

#[test]
fn racket_actions_move_jump_and_turn_as_documented() {
    let mut g = quiet();
    g.set_racket(0, Vector::new(-1.0, 0.2), Vector::ZERO, 0.0);
    g.set_racket(1, Vector::new(1.0, 0.2), Vector::ZERO, 0.0);
    let mut apex = 0.0f32;
    for t in 1..=60 {
        // Keep the ball out of play, high over side 0's baseline.
        g.set_ball(Vector::new(-1.9, 3.0), Vector::ZERO);
        g.step(&[0.0, 1.0, 1.0, 1.0, -1.0, 1.0]).unwrap();
        let (p0, v0, a0) = g.racket(0);
        let (p1, _, a1) = g.racket(1);
        if t == 1 {
            // Jump: v = 3.5 - 9.81 * 0.02, y = 0.2 + v * 0.02; turn 8 rad/s * 0.02.
            assert!(
                (v0.y - 3.3038).abs() < 1e-4 && (p0.y - 0.266076).abs() < 1e-5,
                "{p0:?} {v0:?}"
            );
            assert!(
                (a0 - 0.16).abs() < 1e-6 && (a1 + 0.16).abs() < 1e-6,
                "{a0} {a1}"
            );
            // Player 1 moves towards the net (world -x) at 3 m/s and does not jump.
            assert!((p1.x - 0.94).abs() < 1e-5 && p1.y == 0.2, "{p1:?}");
            let mut o = [0.0; 9];
            g.observe(1, &mut o);
            assert!(
                (o[8] - 0.16).abs() < 1e-6 && (o[2] - 3.0).abs() < 1e-4,
                "{o:?}"
            );
        }
        apex = apex.max(p0.y);
        assert!(a0 <= 1.2 + 1e-6, "{a0}");
    }
    // Apex 0.2 + v^2 / 2g = 0.824 (less a little for the discrete steps); two jumps in 60
    // steps (one arc is ~36 steps), each landing at rest.
    assert!(apex > 0.78 && apex < 0.825, "apex {apex}");
    let (_, _, a0) = g.racket(0);
    assert!(
        (a0 - 1.2).abs() < 1e-6,
        "the angle stops at max_angle: {a0}"
    );
    // No jump from the air: a racket high up with a[1] = 1 keeps falling.
    g.set_racket(0, Vector::new(-1.0, 0.6), Vector::ZERO, 0.0);
    g.set_ball(Vector::new(-1.9, 3.0), Vector::ZERO);
    g.step(&[0.0, 1.0, 0.0, 0.0, 0.0, 0.0]).unwrap();
    let (_, v0, _) = g.racket(0);
    assert!((v0.y + 9.81 * 0.02).abs() < 1e-5, "{v0:?}");
}

#[test]
fn a_racket_hit_reverses_the_ball_and_counts_once() {
    let mut g = quiet();
    park(&mut g);
    g.set_racket(0, Vector::new(-1.0, 0.2), Vector::ZERO, 0.0);
    g.server = 1;
    // The ball flies left into racket 0's vertical face (x = -0.96) at 3 m/s.
    g.set_ball(Vector::new(-0.6, 0.3), Vector::new(-3.0, 0.0));
    let (rewards, events, status, trail) = play_out(&mut g, 100);
    assert_eq!(events.hits, [1, 0], "{events:?}");
    let back = trail.iter().find(|(_, v)| v.x > 0.0).unwrap();
    // Restitution 0.9: back at about 2.7 m/s.
    assert!((back.1.x - 2.7).abs() < 0.15, "{back:?}");
    let mut e = [0.0; EXTRA_DIM];
    g.extra_state(0, &mut e);
    assert_eq!(e[0], 1.0, "side 0 hit last: {e:?}");
    g.extra_state(1, &mut e);
    assert_eq!(e[0], -1.0, "{e:?}");
    // Too slow to clear the net: it lands on side 0's half, so side 0 loses.
    assert!(status.terminated && !status.truncated);
    assert_eq!(rewards, [-1.0, 1.0]);
    assert_eq!((events.misses, events.scores), ([1, 0], [0, 1]));
}

/// Fires the ball into racket 0's face (parked at x = -1) and steps until the contact starts.
fn hit_racket_0(g: &mut Tennis) -> (Events, Status) {
    // First one step with the ball clear of the racket (on the same half), so a contact ends.
    g.set_ball(Vector::new(-0.4, 1.5), Vector::ZERO);
    g.step(&[0.0; 6]).unwrap();
    g.set_ball(Vector::new(-0.6, 0.3), Vector::new(-3.0, 0.0));
    let mut events = Events::default();
    for _ in 0..30 {
        let s = g.step(&[0.0; 6]).unwrap();
        events += s.events;
        if s.events.hits[0] > 0 || s.terminated {
            return (
                events,
                Status {
                    terminated: s.terminated,
                    truncated: s.truncated,
                },
            );
        }
    }
    panic!("the ball never reached racket 0");
}

#[test]
fn a_second_hit_before_the_ball_crosses_loses_the_point() {
    // Regression: self-play agents learnt to juggle the ball on their own half until the time
    // limit (never losing a point); a double hit now loses it, as in real tennis.
    for (limit, faults) in [(1, true), (0, false)] {
        let mut g = Tennis::new(TennisConfig {
            over_net_reward: 0.0,
            max_hits_per_side: limit,
            ..TennisConfig::default()
        });
        park(&mut g);
        g.set_racket(0, Vector::new(-1.0, 0.2), Vector::ZERO, 0.0);
        g.server = 1;
        let (e1, s1) = hit_racket_0(&mut g);
        assert_eq!(e1.hits, [1, 0]);
        assert!(!s1.terminated, "one hit is allowed");
        let (e2, s2) = hit_racket_0(&mut g);
        assert_eq!(e2.hits, [1, 0], "the second contact is a hit");
        assert_eq!(s2.terminated, faults, "limit {limit}");
        if faults {
            assert_eq!((e2.misses, e2.scores), ([1, 0], [0, 1]), "side 0 loses");
        }
    }
    // A visit to the other half restarts the count.
    let mut g = Tennis::new(TennisConfig {
        over_net_reward: 0.0,
        ..TennisConfig::default()
    });
    park(&mut g);
    g.set_racket(0, Vector::new(-1.0, 0.2), Vector::ZERO, 0.0);
    g.server = 1;
    hit_racket_0(&mut g);
    g.set_ball(Vector::new(0.8, 1.5), Vector::ZERO);
    g.step(&[0.0; 6]).unwrap();
    let (e, s) = hit_racket_0(&mut g);
    assert_eq!(e.hits, [1, 0]);
    assert!(!s.terminated, "a new hit after the ball was over: {e:?}");
}

#[test]
fn ball_landing_on_a_half_loses_that_side() {
    for side in 0..2 {
        let mut g = quiet();
        park(&mut g);
        g.server = 1 - side; // not the server rule
        g.set_ball(Vector::new(-sign(side), 0.3), Vector::ZERO);
        let (rewards, events, status, _) = play_out(&mut g, 100);
        // Falling 0.25 m to touch the ground: y = 0.3 - g dt^2 n (n + 1) / 2 <= 0.05 at n = 11.
        assert_eq!(g.elapsed(), 11);
        assert!(status.terminated && !status.truncated, "{status:?}");
        let mut want = [1.0, 1.0];
        want[side] = -1.0;
        assert_eq!(rewards, want, "side {side}");
        assert_eq!(events.misses[side], 1);
        assert_eq!(events.scores[1 - side], 1);
        assert_eq!(events.hits, [0, 0]);
        let mut scene = Scene::default();
        g.draw(&mut scene);
        assert_eq!(scene.score[1 - side], 1, "the winner's pip");
        assert_eq!(scene.score[side], 0);
        assert!(scene.shapes.len() >= 5);
    }
}

#[test]
fn ball_hit_out_loses_for_the_hitter_and_pays_the_over_net_bonus_once() {
    let mut g = Tennis::new(TennisConfig {
        over_net_reward: 0.25,
        ..TennisConfig::default()
    });
    park(&mut g);
    g.set_racket(0, Vector::new(-1.0, 0.2), Vector::ZERO, 0.0);
    g.set_racket(1, Vector::new(0.4, 0.2), Vector::ZERO, 0.0);
    g.server = 1;
    // Racket 0 returns a hard ball high over the net, the racket of side 1 and its baseline.
    g.set_ball(Vector::new(-0.7, 0.3), Vector::new(-8.0, 3.0));
    let (mut bonuses, mut total) = (0, [0.0f32; 2]);
    let mut events = Events::default();
    for _ in 0..100 {
        let s = g.step(&[0.0; 6]).unwrap();
        bonuses += (s.rewards[0] == 0.25) as u32;
        total[0] += s.rewards[0];
        total[1] += s.rewards[1];
        events += s.events;
        if s.terminated {
            break;
        }
    }
    let (p, _) = g.ball();
    assert!(p.x > 2.3 && p.y > 0.05, "the ball went out: {p:?}");
    assert_eq!(bonuses, 1);
    assert_eq!(events.hits, [1, 0]);
    assert!(
        (total[0] - (0.25 - 1.0)).abs() < 1e-6 && total[1] == 1.0,
        "{total:?}"
    );
    assert_eq!((events.misses, events.scores), ([1, 0], [0, 1]));

    // Nobody hit it: the server loses when it goes out, whichever end it leaves by.
    for (server, x, vx) in [(1, 2.2, 3.0), (0, 2.2, 3.0), (0, -2.2, -3.0)] {
        let mut g = quiet();
        park(&mut g);
        g.set_racket(1, Vector::new(1.0, 0.2), Vector::ZERO, 0.0);
        g.set_racket(0, Vector::new(-1.0, 0.2), Vector::ZERO, 0.0);
        g.server = server;
        g.set_ball(Vector::new(x, 1.0), Vector::new(vx, 0.0));
        let (rewards, _, status, _) = play_out(&mut g, 100);
        assert!(status.terminated && g.elapsed() < 5, "{status:?}");
        let mut want = [1.0, 1.0];
        want[server] = -1.0;
        assert_eq!(rewards, want, "server {server}");
    }
}

#[test]
fn episode_is_truncated_at_the_time_limit() {
    // A ball served from 1.2 m or higher needs > 20 steps to fall: idling cannot end it.
    let mut g = Tennis::new(TennisConfig {
        max_steps: 15,
        ..TennisConfig::default()
    });
    testing::assert_time_limit(&mut g, 15);
    let mut e = [0.0; EXTRA_DIM];
    g.extra_state(0, &mut e);
    assert_eq!(e[3], 0.0, "no time left: {e:?}");
}

#[test]
fn deterministic_and_seed_dependent() {
    testing::assert_deterministic(&mut || Box::new(game()));
}

#[test]
fn mirroring_swaps_observations() {
    let mut g = game();
    g.reset(3);
    for _ in 0..5 {
        g.step(&[0.3, 0.9, 0.5, -0.7, 0.2, -0.4]).unwrap();
    }
    testing::assert_mirror_swaps(&mut g);
    // After a hit, the rule state (last hitter, pending bonus) must swap too.
    park(&mut g);
    g.set_racket(0, Vector::new(-1.0, 0.2), Vector::ZERO, 0.0);
    g.set_ball(Vector::new(-0.7, 0.3), Vector::new(-8.0, 3.0));
    while g.last_hitter.is_none() {
        g.step(&[0.0; 6]).unwrap();
    }
    testing::assert_mirror_swaps(&mut g);
}

#[test]
fn symmetric_position_looks_the_same_to_both_players() {
    let mut g = game();
    g.set_racket(0, Vector::new(-1.2, 0.45), Vector::new(0.5, 1.0), 0.3);
    g.set_racket(1, Vector::new(1.2, 0.45), Vector::new(-0.5, 1.0), -0.3);
    g.set_ball(Vector::new(0.0, 1.0), Vector::new(0.0, 2.0));
    let (mut o0, mut o1) = ([0.0; 9], [0.0; 9]);
    g.observe(0, &mut o0);
    g.observe(1, &mut o1);
    assert_eq!(o0, o1);
    assert_eq!(o0, [-1.2, 0.45, 0.5, 1.0, 0.0, 1.0, 0.0, 2.0, 0.3]);
}

#[test]
fn bad_actions_are_rejected_or_clipped() {
    testing::assert_bad_actions(&mut game());
}

#[test]
fn scripted_beats_random() {
    // Random rarely hits the ball at all; scripted returns nearly every ball: observed
    // margin ~2.0 (the maximum is 2.2 with the over-net bonus).
    testing::assert_scripted_beats_random(&mut game(), &mut Scripted::default(), 20, 1.5);
}

#[test]
fn scripted_rallies_against_itself() {
    let m = head_to_head(
        &mut game(),
        &mut Scripted::default(),
        &mut Scripted::default(),
        4,
        7,
    )
    .unwrap();
    let hits: u32 = m.events.iter().map(|e| e.paddle_bounces()).sum();
    assert!(
        hits >= 4 * 6,
        "scripted players should rally: {hits} hits in 4 points"
    );
}
