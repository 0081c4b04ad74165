use super::scripted::fold;
use super::*;
use crate::games::testing;
use crate::{Policy, RandomPolicy, Shape, Step, head_to_head};

fn game() -> Pong {
    Pong::new(PongConfig::default())
}

fn with(reward: PongReward, hit_reward: f32) -> Pong {
    Pong::new(PongConfig {
        reward,
        hit_reward,
        ..PongConfig::default()
    })
}

fn v(x: f32, y: f32) -> Vector {
    Vector::new(x, y)
}

fn obs(g: &Pong, player: usize) -> [f32; OBS_DIM] {
    let mut o = [0.0; OBS_DIM];
    g.observe(player, &mut o);
    o
}

/// Paddles at home, at rest, `y` = `ys`.
fn home(ys: [f32; 2]) -> [Vector; 2] {
    [v(-PADDLE_HOME_X, ys[0]), v(PADDLE_HOME_X, ys[1])]
}

/// Steps with zero actions until an event happens (at most `limit` steps).
fn step_until_event(g: &mut Pong, limit: usize) -> Step {
    for _ in 0..limit {
        let s = g.step(&[0.0; 4]).expect("valid");
        if !s.events.is_empty() {
            return s;
        }
    }
    panic!(
        "no event within {limit} steps: ball {:?} {:?}",
        g.ball(),
        g.ball_velocity()
    );
}

#[test]
fn specs_name_the_reward_tables() {
    let s = game().spec().clone();
    assert_eq!(
        (s.name.as_str(), s.players, s.players_per_side),
        ("pong", 2, 1)
    );
    assert_eq!((s.obs_dim, s.action_dim, s.extra_state_dim), (13, 2, 0));
    assert_eq!((s.max_steps, s.dt), (200, 0.05));
    assert_eq!(with(PongReward::Cooperative, 0.1).spec().name, "pong-coop");
}

#[test]
fn reward_names_are_kebab_case_and_bad_configs_are_refused() {
    use serde::Deserialize;
    use serde::de::IntoDeserializer;
    use serde::de::value::{Error, StrDeserializer};
    let parse =
        |s: &str| PongReward::deserialize::<StrDeserializer<'_, Error>>(s.into_deserializer());
    assert_eq!(
        parse("cooperative").expect("known"),
        PongReward::Cooperative
    );
    assert_eq!(
        parse("competitive").expect("known"),
        PongReward::Competitive
    );
    assert!(parse("Cooperative").is_err());
    assert_eq!(PongConfig::default().reward, PongReward::Competitive);
    assert!(PongConfig::default().validate().is_ok());

    let bad = [
        PongConfig {
            max_ball_speed: 1.0,
            ..PongConfig::default()
        },
        PongConfig {
            dt: f32::NAN,
            ..PongConfig::default()
        },
        PongConfig {
            max_steps: 0,
            ..PongConfig::default()
        },
        PongConfig {
            paddle_half_extents: [0.03, 0.95],
            ..PongConfig::default()
        },
        PongConfig {
            hit_reward: f32::INFINITY,
            ..PongConfig::default()
        },
    ];
    for cfg in bad {
        assert!(Pong::try_new(cfg.clone()).is_err());
        let err = cfg
            .validate()
            .expect_err("invalid config accepted")
            .to_string();
        assert!(err.starts_with("invalid pong config:"), "{err}");
    }
    let err = PongConfig {
        max_ball_speed: 1.0,
        ..PongConfig::default()
    }
    .validate()
    .expect_err("max_ball_speed below ball_speed accepted")
    .to_string();
    assert!(
        err.contains("max_ball_speed (1) must be at least ball_speed (2)"),
        "{err}"
    );
}

#[test]
fn episode_is_truncated_after_200_steps() {
    testing::assert_time_limit(&mut game(), 200);
    // Misses do not end the episode either.
    let mut g = game();
    g.reset(4);
    let mut misses = 0;
    for _ in 0..199 {
        let s = g.step(&[0.0; 4]).expect("valid");
        assert!(!s.terminated && !s.truncated);
        misses += s.events.misses.iter().sum::<u32>();
    }
    assert!(misses > 0, "idle paddles never missed");
}

#[test]
fn deterministic_and_seed_dependent() {
    testing::assert_deterministic(&mut || Box::new(game()));
}

#[test]
fn bad_actions_are_rejected_or_clipped() {
    testing::assert_bad_actions(&mut game());
}

#[test]
fn mirroring_swaps_observations() {
    let mut g = game();
    g.reset(3);
    for _ in 0..7 {
        g.step(&[0.3, -0.8, 0.9, 0.4]).expect("valid");
    }
    testing::assert_mirror_swaps(&mut g);
}

#[test]
fn symmetric_position_looks_the_same_to_both_players() {
    let mut g = game();
    g.set_state(
        [v(-1.4, 0.3), v(1.4, 0.3)],
        [Vector::ZERO; 2],
        v(0.0, -0.2),
        v(0.0, 0.5),
    );
    let (o0, o1) = (obs(&g, 0), obs(&g, 1));
    assert_eq!(o0, o1);
    assert_eq!(
        o0,
        [
            -1.4, 0.0, 0.3, 0.0, 1.4, 0.0, 0.3, 0.0, 0.0, 0.0, -0.2, 0.5, 1.0
        ]
    );
    // Mirroring a symmetric position changes nothing.
    g.mirror();
    assert_eq!(obs(&g, 0), o0);
}

#[test]
fn observations_are_in_each_players_mirrored_frame() {
    let mut g = game();
    g.set_state(
        [v(-1.2, 0.1), v(0.9, -0.4)],
        [v(0.5, 1.0), v(-2.0, 0.0)],
        v(0.3, 0.2),
        v(1.5, -1.0),
    );
    assert_eq!(
        obs(&g, 0),
        [
            -1.2, 0.5, 0.1, 1.0, 0.9, -2.0, -0.4, 0.0, 0.3, 1.5, 0.2, -1.0, 1.0
        ]
    );
    assert_eq!(
        obs(&g, 1),
        [
            -0.9, 2.0, -0.4, 0.0, 1.2, -0.5, 0.1, 1.0, -0.3, -1.5, 0.2, -1.0, 1.0
        ]
    );
    let mut state = [0.0; 26];
    g.state(1, &mut state);
    assert_eq!(state[..13], obs(&g, 1));
    assert_eq!(state[13..], obs(&g, 0));
}

#[test]
fn actions_move_paddles_toward_the_net_and_plus_y_in_both_frames() {
    let mut g = game();
    g.set_state(
        home([0.0, 0.0]),
        [Vector::ZERO; 2],
        v(0.0, 0.9),
        v(0.0, 0.0),
    );
    let s = g.step(&[1.0, 0.5, 1.0, 0.5]).expect("valid");
    assert!(s.events.is_empty());
    let (dx, dy) = (3.0 * 0.05, 1.5 * 0.05);
    assert!(
        (g.paddle(0) - v(-PADDLE_HOME_X + dx, dy)).length() < 1e-5,
        "{:?}",
        g.paddle(0)
    );
    assert!(
        (g.paddle(1) - v(PADDLE_HOME_X - dx, dy)).length() < 1e-5,
        "{:?}",
        g.paddle(1)
    );
    for p in 0..2 {
        let o = obs(&g, p);
        assert_eq!((o[1], o[3]), (3.0, 1.5), "player {p}: {o:?}");
        assert!((o[0] - (-PADDLE_HOME_X + dx)).abs() < 1e-5);
    }
    assert!((s.observations[12] - (1.0 - 1.0 / 200.0)).abs() < 1e-6);
}

#[test]
fn paddles_never_leave_their_boxes() {
    let mut g = game();
    let max_y = g.config().paddle_max_y();
    for a in [[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]] {
        g.reset(1);
        for _ in 0..60 {
            g.step(&[a[0], a[1], a[0], a[1]]).expect("valid");
            for s in 0..2 {
                let p = g.paddle(s);
                let x = -facing(s) * p.x; // distance from the net, on the own side
                assert!(
                    (PADDLE_MIN_X - 1e-5..=PADDLE_MAX_X + 1e-5).contains(&x),
                    "side {s} at {p:?}"
                );
                assert!(p.y.abs() <= max_y + 1e-5, "side {s} at {p:?}");
            }
        }
        // Pressed against a limit, the reported velocity is zero, not the commanded one.
        for s in 0..2 {
            assert!(
                g.paddle_velocity(s).length() < 1e-3,
                "{:?}",
                g.paddle_velocity(s)
            );
        }
    }
}

/// Drives the ball with resting paddles that are teleported (at zero velocity) to where the
/// ball will arrive while it is still far away, so it never misses. Returns the events and the
/// largest relative error of the ball's speed.
fn rally_with_resting_paddles(g: &mut Pong, steps: usize) -> (Events, f32) {
    let speed = 2.5; // inside [ball_speed, max_ball_speed]: the regulation never acts
    g.set_state(
        home([0.0, 0.0]),
        [Vector::ZERO; 2],
        v(0.0, 0.1),
        v(-1.5, 2.0),
    );
    let (r, [hw, hh]) = (g.cfg.ball_radius, g.cfg.paddle_half_extents);
    let mut events = Events::default();
    let mut worst = 0.0f32;
    for _ in 0..steps {
        let (b, u) = (g.ball(), g.ball_velocity());
        for s in 0..2 {
            let p = g.paddle(s);
            let dx = p.x - b.x;
            if dx.abs() > 0.4 && dx * u.x > 0.0 {
                let arrive = (dx.abs() - hw - r) / u.x.abs();
                // Up to the wall (beyond the game's own limit), so that no ball slips past.
                let y = fold(b.y + u.y * arrive, HALF_WIDTH - r)
                    .clamp(hh - HALF_WIDTH, HALF_WIDTH - hh);
                let body = g.world.body_mut(g.paddles[s]);
                body.set_translation(v(p.x, y), true);
                body.set_linvel(Vector::ZERO, true);
            }
        }
        let mut rewards = [0.0; 2];
        events += g.advance(&[0.0; 4], &mut rewards).events;
        worst = worst.max((g.ball_velocity().length() - speed).abs() / speed);
    }
    (events, worst)
}

#[test]
fn walls_and_resting_paddles_conserve_ball_speed() {
    for shortcut in [true, false] {
        let mut g = Pong::new(PongConfig {
            max_steps: 10_000,
            ..PongConfig::default()
        });
        g.shortcut = shortcut;
        let (events, worst) = rally_with_resting_paddles(&mut g, 3000);
        assert_eq!(events.misses, [0, 0], "shortcut {shortcut}");
        assert!(events.wall_bounces >= 50, "{events:?}");
        assert!(events.hits[0] >= 10 && events.hits[1] >= 10, "{events:?}");
        assert!(
            worst < 1e-4,
            "shortcut {shortcut}: relative speed error {worst}"
        );
    }
}

#[test]
fn ball_stays_on_the_table_and_is_served_after_a_miss() {
    let mut g = game();
    let c = g.config().clone();
    let mut policy = RandomPolicy::new(8);
    let mut a = [0.0; 4];
    let mut total = Events::default();
    for ep in 0..60 {
        g.reset(ep);
        for _ in 0..200 {
            policy.act(&[], &mut a);
            let s = g.step(&a).expect("valid");
            total += s.events;
            let (b, u) = (g.ball(), g.ball_velocity());
            let missed = s.events.misses.iter().sum::<u32>() > 0;
            assert!(
                b.y.abs() <= HALF_WIDTH - c.ball_radius + 0.01,
                "off the table: {b:?} {u:?}"
            );
            if missed {
                assert_eq!(b, Vector::ZERO, "not served from the centre");
                assert!((u.length() - c.ball_speed).abs() < 1e-5);
                assert!(
                    u.x.abs() >= u.length() * SERVE_ANGLE.cos() - 1e-5,
                    "serve too steep: {u:?}"
                );
            } else {
                assert!(
                    b.x.abs() <= HALF_LENGTH + c.ball_radius,
                    "past an end line without a miss: {b:?}"
                );
            }
            let speed = u.length();
            assert!(
                speed >= c.ball_speed - 1e-4 && speed <= c.max_ball_speed + 1e-4,
                "speed {speed}"
            );
            assert!(
                u.x.abs() >= MIN_VX_FRACTION * speed - 1e-4,
                "too steep: {u:?}"
            );
        }
    }
    assert!(
        total.hits[0] > 50 && total.hits[1] > 50 && total.wall_bounces > 100,
        "{total:?}"
    );
}

#[test]
fn misses_pay_table_1_and_table_2() {
    for (reward, expected) in [
        (PongReward::Competitive, [[-1.0, 1.0], [1.0, -1.0]]),
        (PongReward::Cooperative, [[-1.0, -1.0], [-1.0, -1.0]]),
    ] {
        for side in 0..2 {
            let mut g = with(reward, 0.0);
            // The ball heads past side's end line, that paddle waits at the other wall.
            let f = facing(side);
            let mut ys = [0.0; 2];
            ys[side] = -0.7;
            g.set_state(
                home(ys),
                [Vector::ZERO; 2],
                v(-f * 1.2, 0.5),
                v(-f * 2.0, 0.0),
            );
            let s = step_until_event(&mut g, 20);
            assert_eq!(s.rewards, expected[side], "{reward:?}, side {side} missed");
            let mut misses = [0; 2];
            misses[side] = 1;
            assert_eq!(s.events.misses, misses);
            assert_eq!(s.events.scores, [misses[1], misses[0]]);
            assert_eq!(s.events.hits, [0, 0]);
            assert_eq!(g.points(), s.events.scores);
            assert_eq!(g.ball(), Vector::ZERO, "the ball is served again");
        }
    }
}

#[test]
fn a_hit_pays_hit_reward_to_the_hitter_once() {
    for reward in [PongReward::Competitive, PongReward::Cooperative] {
        for side in 0..2 {
            let mut g = with(reward, 0.25);
            let f = facing(side);
            g.set_state(
                home([0.0, 0.0]),
                [Vector::ZERO; 2],
                v(-f * 0.9, 0.05),
                v(-f * 2.0, 0.3),
            );
            let s = step_until_event(&mut g, 20);
            let mut hits = [0; 2];
            hits[side] = 1;
            assert_eq!(s.events.hits, hits, "{reward:?} side {side}");
            let mut expected = [0.0; 2];
            expected[side] = 0.25;
            assert_eq!(s.rewards, expected);
            assert!(
                f * g.ball_velocity().x > 0.0,
                "the ball did not come back: {:?}",
                g.ball_velocity()
            );
            // Flying back toward the other side: nothing more.
            for _ in 0..5 {
                let s = g.step(&[0.0; 4]).expect("valid");
                assert_eq!(s.events.hits, [0, 0]);
                assert_eq!(s.rewards, [0.0, 0.0]);
            }
        }
    }
}

#[test]
fn a_moving_paddle_speeds_the_ball_up_within_bounds() {
    let mut g = game();
    // Paddle 0 near the net, driven into a fast ball: one bounce, capped at max_ball_speed.
    g.set_state(
        [v(-0.6, 0.0), v(1.5, 0.0)],
        [Vector::ZERO; 2],
        v(-0.1, 0.0),
        v(-4.0, 0.0),
    );
    let mut hits = [0; 2];
    for _ in 0..4 {
        hits[0] += g.step(&[1.0, 0.0, 0.0, 0.0]).expect("valid").events.hits[0];
    }
    assert_eq!(hits[0], 1);
    let u = g.ball_velocity();
    assert!(u.x > 0.0 && (u.length() - 4.0).abs() < 1e-4, "{u:?}");

    // A paddle moving along y cannot turn a ball vertical: |vx| stays above 30% of the speed.
    let mut g = game();
    g.set_state(
        home([0.0, 0.0]),
        [Vector::ZERO; 2],
        v(-1.0, 0.16),
        v(-2.0, 0.0),
    );
    for _ in 0..12 {
        let s = g.step(&[0.0, 1.0, 0.0, 0.0]).expect("valid");
        let u = g.ball_velocity();
        assert!(
            u.x.abs() >= MIN_VX_FRACTION * u.length() - 1e-4,
            "{u:?} {:?}",
            s.events
        );
    }
}

#[test]
fn a_fast_ball_does_not_pass_through_a_fast_paddle() {
    let mut g = game();
    for i in 0..40 {
        let y = -0.15 + 0.3 * i as f32 / 39.0;
        let x0 = -0.5 - 0.013 * i as f32; // vary the phase of the steps
        g.reset(i);
        g.set_state(home([0.0, 0.0]), [Vector::ZERO; 2], v(x0, y), v(-4.0, 0.0));
        let mut hits = 0;
        for _ in 0..10 {
            let s = g.step(&[1.0, 0.0, 0.0, 0.0]).expect("valid");
            assert_eq!(
                s.events.misses,
                [0, 0],
                "ball {i} passed through the paddle"
            );
            hits += s.events.hits[0];
        }
        assert_eq!(hits, 1, "ball {i}");
        assert!(g.ball_velocity().x > 0.0);
    }
}

#[test]
fn free_flight_shortcut_matches_rapier_steps() {
    let (mut fast, mut slow) = (game(), game());
    slow.shortcut = false;
    let mut policy = RandomPolicy::new(5);
    let mut a = [0.0; 4];
    let (mut ef, mut es) = (Events::default(), Events::default());
    for ep in 0..10 {
        fast.reset(ep);
        slow.reset(ep);
        for t in 0..200 {
            policy.act(&[], &mut a);
            let (sf, ss) = (fast.step(&a).expect("valid"), slow.step(&a).expect("valid"));
            ef += sf.events;
            es += ss.events;
            testing::close(
                &sf.observations,
                &ss.observations,
                &format!("episode {ep}, step {t}"),
            );
        }
    }
    assert_eq!(ef, es);
}

#[test]
fn scripted_beats_random() {
    testing::assert_scripted_beats_random(&mut game(), &mut Scripted, 20, 1.0);
}

#[test]
fn scripted_bounces_the_ball_more_than_random_in_coop() {
    let mut g = with(PongReward::Cooperative, 0.1);
    let bounces =
        |m: &crate::Matchup, side: usize| m.events.iter().map(|e| e.hits[side]).sum::<u32>();
    let (mut r1, mut r2) = (RandomPolicy::new(1), RandomPolicy::new(2));
    let random = head_to_head(&mut g, &mut r1, &mut r2, 20, 7).expect("valid");
    let scripted = head_to_head(&mut g, &mut Scripted, &mut Scripted, 20, 7).expect("valid");
    let (rb, sb) = (
        bounces(&random, 0) + bounces(&random, 1),
        bounces(&scripted, 0) + bounces(&scripted, 1),
    );
    // Random pairs miss all the time, and every serve starts a short trip; scripted pairs never
    // miss, so their bounces are bounded by the ball's travel time.
    assert!(
        sb as f32 >= 1.25 * rb.max(1) as f32,
        "scripted pair {sb} bounces vs random pair {rb}"
    );
    assert!(
        scripted.events.iter().all(|e| e.misses == [0, 0]),
        "scripted players missed"
    );
    assert!(
        scripted.mean_a() > random.mean_a() + 1.0,
        "{} vs {}",
        scripted.mean_a(),
        random.mean_a()
    );
    // Against random, the scripted side makes most of the bounces.
    let mixed =
        head_to_head(&mut g, &mut Scripted, &mut RandomPolicy::new(3), 20, 7).expect("valid");
    assert!(
        bounces(&mixed, 0) > bounces(&mixed, 1),
        "{} vs {}",
        bounces(&mixed, 0),
        bounces(&mixed, 1)
    );
}

#[test]
fn scripted_aims_at_the_folded_crossing_point() {
    assert!((fold(0.5, 1.0) - 0.5).abs() < 1e-6);
    assert!((fold(1.3, 1.0) - 0.7).abs() < 1e-6);
    assert!((fold(-1.3, 1.0) + 0.7).abs() < 1e-6);
    assert!((fold(3.5, 1.0) + 0.5).abs() < 1e-6);
    // Ball coming down at 45 degrees from (0, 0.5): it meets the wall at y = 0.96 and comes back.
    let mut o = [0.0; OBS_DIM];
    o[0] = -1.45;
    (o[8], o[9], o[10], o[11]) = (0.0, -1.0, 0.5, 1.0);
    let mut a = [0.0; 2];
    Scripted.act(&o, &mut a);
    // Crossing at reach 1.45: 0.5 + 1.45 = 1.95, folded at 0.96: -0.03; the paddle is at 0.
    assert!(a[1] < 0.0 && a[1] > -0.5, "{a:?}");
    assert!(a[0].abs() < 1e-5, "{a:?}");
}

#[test]
fn draw_shows_table_paddles_ball_and_score() {
    let mut g = with(PongReward::Competitive, 0.0);
    g.set_state(
        home([-0.7, 0.0]),
        [Vector::ZERO; 2],
        v(-1.2, 0.5),
        v(-2.0, 0.0),
    );
    step_until_event(&mut g, 20);
    let mut scene = Scene::default();
    g.draw(&mut scene);
    assert_eq!(scene.score, [0, 1]);
    let b = scene.bounds;
    assert!(b[0] < -HALF_LENGTH && b[2] > HALF_LENGTH && b[1] < -HALF_WIDTH && b[3] > HALF_WIDTH);
    let color = |want: Rgba| {
        scene.shapes.iter().filter(|s| matches!(s, Shape::Rect { color, .. } | Shape::Circle { color, .. } | Shape::Line { color, .. } if *color == want)).count()
    };
    assert_eq!(color(Rgba::WALL), 2);
    assert_eq!(
        (color(Rgba::SIDE0), color(Rgba::SIDE1), color(Rgba::BALL)),
        (1, 1, 1)
    );
    assert!(scene.shapes.contains(&Shape::Circle {
        center: [0.0, 0.0],
        radius: 0.04,
        color: Rgba::BALL
    }));
    g.mirror();
    scene.clear();
    g.draw(&mut scene);
    assert_eq!(scene.score, [1, 0], "mirroring swaps the points");
}

/// The yardstick's strength, characterised: shots from anywhere on the opponent's half, at the
/// legal speeds and angles, against the scripted paddle waiting in the middle or at either end
/// of its reach. `docs/diagnosis.md` derives the outcome from the speeds: the fastest ball needs
/// about 0.39 s to cross the table, the paddle at most 0.25 s to reach any crossing point from
/// the middle, so a policy cannot make it miss and can beat it only on the hit bonus.
#[test]
fn scripted_returns_every_legal_shot() {
    let cfg = PongConfig::default();
    let max_y = cfg.paddle_max_y();
    let (mut shots, mut missed) = (0, Vec::new());
    for x in [0.18f32, 0.5, 1.0, 1.5] {
        for speed in [cfg.ball_speed, 3.0, cfg.max_ball_speed] {
            for frac in [MIN_VX_FRACTION, 0.45, 0.7, 0.9, 1.0] {
                for vy_sign in [-1.0f32, 1.0] {
                    for y in [-0.9f32, -0.45, 0.0, 0.45, 0.9] {
                        for py in [-max_y, 0.0, max_y] {
                            let vx = -frac * speed;
                            let vy = vy_sign * (speed * speed - vx * vx).max(0.0).sqrt();
                            let mut g = game();
                            g.set_state(
                                [v(-1.45, py), v(PADDLE_MAX_X, 0.0)],
                                [v(0.0, 0.0); 2],
                                v(x, y),
                                v(vx, vy),
                            );
                            shots += 1;
                            let mut a = [0.0f32; 4];
                            for _ in 0..200 {
                                let o = obs(&g, 0);
                                Scripted.act(&o, &mut a[..2]);
                                let s = g.step(&a).expect("valid");
                                if s.events.hits[0] > 0 {
                                    break;
                                }
                                if s.events.misses[0] > 0 {
                                    missed.push((x, speed, frac, vy, y, py));
                                    break;
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    // The only misses: a straight ball at the top speed, struck at the net along one wall, while
    // the paddle waits at the other end of its reach. In play the paddle is never there at that
    // moment: it returns to the middle while the ball travels away (at least 0.39 s; it needs at
    // most 0.25 s), and from the middle it returns everything.
    assert_eq!(shots, 1800);
    assert_eq!(missed.len(), 4, "{missed:?}");
    for &(x, speed, frac, _, y, py) in &missed {
        assert!(
            x < 0.2 && speed == cfg.max_ball_speed && frac == 1.0,
            "{missed:?}"
        );
        assert!(
            y.abs() == 0.9 && py.abs() == max_y && y * py < 0.0,
            "{missed:?}"
        );
    }
}
