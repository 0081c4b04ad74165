//! Tests of soccer: physics invariants, rules, mirroring, determinism, scripted play.

use super::*;
use crate::Step;
use crate::games::testing;

fn game() -> Soccer {
    Soccer::new(SoccerConfig::default())
}

fn v(x: f32, y: f32) -> Vector {
    Vector::new(x, y)
}

fn obs(g: &Soccer, p: usize) -> [f32; OBS_DIM] {
    let mut o = [0.0; OBS_DIM];
    g.observe(p, &mut o);
    o
}

/// Rolls the ball from x = 2.85 at 2 m/s into the goal at `dir * L` (players far away).
/// Hand computation, damping 1 / (1 + 0.05 * 0.6) per step: x = 2.947, 3.041, 3.133; the
/// goal needs x > L + r = 3.1, so it falls on step 3: winners get 1 - 3 / 500 = 0.994.
fn roll_into_goal(dir: f32) -> (Vec<Step>, Soccer) {
    let mut g = game();
    g.set_ball(v(2.85 * dir, 0.0), v(2.0 * dir, 0.0));
    let steps: Vec<Step> = (0..3)
        .map(|_| g.step(&[0.0; 12]).expect("valid actions"))
        .collect();
    (steps, g)
}

#[test]
fn a_ball_rolling_into_either_goal_scores() {
    for (dir, scorer) in [(1.0, 0), (-1.0, 1)] {
        let (steps, g) = roll_into_goal(dir);
        for s in &steps[..2] {
            assert!(
                !s.terminated && !s.truncated && s.rewards == [0.0; 4],
                "{s:?}"
            );
            assert_eq!(s.events.scores, [0, 0]);
        }
        let s = &steps[2];
        assert!(
            s.terminated && !s.truncated,
            "{s:?} ball {:?}",
            g.ball_position()
        );
        let mut want = [-1.0; 4];
        want[2 * scorer] = 1.0 - 3.0 / 500.0;
        want[2 * scorer + 1] = 1.0 - 3.0 / 500.0;
        assert_eq!(s.rewards, want);
        let mut one = [0; 2];
        one[scorer] = 1;
        assert_eq!((s.events.scores, s.events.misses), (one, [one[1], one[0]]));
        let mut scene = Scene::default();
        g.draw(&mut scene);
        assert_eq!(scene.score, one);
    }
}

#[test]
fn an_own_goal_counts_for_the_other_side() {
    let mut g = game();
    // Player 0 faces its own goal (heading pi) and runs the ball into it.
    g.set_player(0, v(-2.3, 0.0), Vector::ZERO, PI);
    g.set_ball(v(-2.6, 0.0), Vector::ZERO);
    let mut total = Events::default();
    let mut a = [0.0; 12];
    a[0] = 1.0;
    for _ in 0..30 {
        let s = g.step(&a).expect("valid actions");
        total += s.events;
        if s.terminated {
            let win = 1.0 - g.elapsed() as f32 / 500.0;
            assert_eq!(s.rewards, [-1.0, -1.0, win, win]);
            assert_eq!(
                (total.scores, total.misses, total.hits),
                ([0, 1], [1, 0], [1, 0])
            );
            return;
        }
    }
    panic!("no own goal: ball {:?}", g.ball_position());
}

#[test]
fn the_ball_stays_on_the_pitch_or_in_a_goal() {
    let (mut g, c) = (game(), SoccerConfig::default());
    let mut rng = Pcg64Mcg::seed_from_u64(3);
    let (mut goals, mut bounces, mut rewards) = (0, 0, [0.0; 4]);
    let tol = 0.05; // half the ball radius
    for t in 0..4000 {
        let b = g.ball_position();
        if t % 20 == 0 && b.x.abs() < c.half_length - 0.4 && b.y.abs() < c.half_width - 0.4 {
            // Hard random kicks, faster than any player can kick (away from walls: a
            // teleported velocity skips the predictive contacts of one step).
            let (a, speed) = (rng.random_range(-PI..PI), rng.random_range(2.0..6.0));
            g.set_ball(g.ball_position(), dir(a) * speed);
        }
        let a: Vec<f32> = (0..12).map(|_| rng.random_range(-1.0..=1.0)).collect();
        let s = g.step_into(&a, &mut rewards).expect("valid actions");
        let b = g.ball_position();
        // Distance from the ball's centre to the nearest wall: at most `tol` inside its radius.
        let gap = wall_boxes(&c)
            .iter()
            .map(|&[x0, x1, y0, y1]| {
                v(
                    (x0 - b.x).max(b.x - x1).max(0.0),
                    (y0 - b.y).max(b.y - y1).max(0.0),
                )
                .length()
            })
            .fold(f32::INFINITY, f32::min);
        let inside = b.x.abs() < c.half_length + c.goal_depth && b.y.abs() < c.half_width;
        assert!(
            inside && gap >= c.ball_radius - tol,
            "step {t}: ball at {b:?}, {gap} from a wall"
        );
        goals += s.events.scores[0] + s.events.scores[1];
        bounces += s.events.wall_bounces;
        if s.status.done() {
            g.reset(t);
        }
    }
    assert!(
        goals > 0 && bounces > 50,
        "goals {goals}, wall bounces {bounces}"
    );
}

#[test]
fn vision_is_a_cone_of_limited_range() {
    let mut g = game();
    g.set_player(0, v(0.0, 0.0), Vector::ZERO, 0.0);
    g.set_player(1, v(1.0, 0.5), Vector::ZERO, 0.0); // 27 degrees ahead: seen
    g.set_player(2, v(0.0, -1.0), Vector::ZERO, PI); // 90 degrees off (fov 150): unseen
    g.set_player(3, v(4.5, 0.0), Vector::ZERO, PI); // dead ahead but 4.5 > 4: unseen
    g.set_ball(v(-1.0, 0.0), v(0.3, 0.0)); // behind
    let o = obs(&g, 0);
    assert_eq!(o[..6], [0.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
    assert_eq!(o[6..11], [0.0; 5], "ball behind must be zeroed");
    assert_eq!(o[11..14], [1.0, 0.5, 1.0]);
    assert_eq!(o[14..20], [0.0; 6]);
    g.set_ball(v(1.0, -0.3), v(0.5, 0.2));
    g.set_player(2, v(0.5, -1.2), Vector::ZERO, PI); // 67 degrees off: seen
    let o = obs(&g, 0);
    assert_eq!(o[6..11], [1.0, -0.3, 0.5, 0.2, 1.0]);
    assert_eq!(o[14..17], [0.5, -1.2, 1.0]);
    // Player 2 (side 1) facing -x sees the ball ahead of it, in its rotated frame.
    g.set_player(2, v(2.0, 0.0), Vector::ZERO, PI);
    let o = obs(&g, 2);
    testing::close(
        &o[..11],
        &[-2.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.3, -0.5, -0.2, 1.0],
        "side 1 view",
    );
}

#[test]
fn running_into_the_ball_kicks_it_once() {
    let mut g = game();
    g.set_player(0, v(-1.0, 0.0), Vector::ZERO, 0.0);
    g.set_player(2, v(2.0, 1.5), Vector::ZERO, PI);
    g.set_player(3, v(2.0, -1.5), Vector::ZERO, PI);
    g.set_ball(Vector::ZERO, Vector::ZERO);
    let mut a = [0.0; 12];
    a[0] = 1.0;
    let mut total = Events::default();
    for _ in 0..12 {
        total += g.step(&a).expect("valid actions").events;
    }
    assert_eq!(total.hits, [1, 0], "{total:?}");
    let (b, bv) = (g.ball_position(), g.ball_velocity());
    // The player (accelerating 1 m/s per step to 2 m/s) reaches the ball 0.75 m away at
    // step ~8; the light bouncy ball leaves faster than the player's top speed.
    assert!(
        b.x > 0.4 && bv.x > 2.0 && b.y.abs() < 0.05,
        "ball {b:?} {bv:?}"
    );
    assert!(g.player_position(0).x < b.x - 0.25);
}

#[test]
fn only_opponents_in_contact_count_as_collisions() {
    let mut g = game();
    // Teammates 0 and 1 shoulder to shoulder: no collision event.
    g.set_player(1, v(-1.2, 0.29), Vector::ZERO, 0.0);
    g.set_player(0, v(-1.2, 0.6), Vector::ZERO, 0.0);
    let mut a = [0.0; 12];
    a[4] = 1.0; // player 1 strafes left, into player 0
    let s = g.step(&a).expect("valid actions");
    let pc = g.player_colliders;
    assert!(
        g.world.touching(pc[0], pc[1]) && s.events.collisions == 0,
        "{s:?}"
    );
    // Players 0 and 2 run into each other head on.
    g.set_player(0, v(-0.4, 1.5), Vector::ZERO, 0.0);
    g.set_player(2, v(0.4, 1.5), Vector::ZERO, PI);
    let (mut a, mut steps) = ([0.0; 12], 0);
    (a[0], a[6]) = (1.0, 1.0);
    for _ in 0..10 {
        steps += g.step(&a).expect("valid actions").events.collisions;
    }
    // They meet after ~5 steps (0.5 m to close at up to 4 m/s) and keep pushing.
    assert!((3..=7).contains(&steps), "{steps} collision steps");
}

#[test]
fn mirroring_swaps_sides() {
    let mut g = game();
    g.reset(3);
    let a: Vec<f32> = (0..12).map(|i| ((i * 7 % 5) as f32 - 2.0) / 2.0).collect();
    for _ in 0..30 {
        g.step(&a).expect("valid actions");
    }
    testing::assert_mirror_swaps(&mut g);
    // A position symmetric under the 180-degree rotation: players 0/2 and 1/3 see the same.
    g.set_ball(Vector::ZERO, Vector::ZERO);
    for (p, x, vel, h) in [
        (0, v(-1.0, 0.4), v(0.5, -0.2), 0.3),
        (1, v(-2.0, -0.7), v(0.1, 0.3), -0.8),
    ] {
        g.set_player(p, x, vel, h);
        g.set_player(p + 2, -x, -vel, h + PI);
    }
    testing::close(&obs(&g, 0), &obs(&g, 2), "players 0 and 2");
    testing::close(&obs(&g, 1), &obs(&g, 3), "players 1 and 3");
    assert_eq!(obs(&g, 0)[10], 1.0, "the ball should be in view");
    let (mut e0, mut e1) = ([0.0; EXTRA_DIM], [0.0; EXTRA_DIM]);
    g.extra_state(0, &mut e0);
    g.extra_state(1, &mut e1);
    testing::close(&e0, &e1, "extra states");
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
fn episode_is_truncated_at_max_steps() {
    testing::assert_time_limit(&mut game(), 500);
}

#[test]
fn scripted_beats_random() {
    // Scripted scores in most episodes (return ~0.7-0.9, random's -1); 0.5 leaves room.
    testing::assert_scripted_beats_random(&mut game(), &mut Scripted, 20, 0.5);
}

#[test]
fn draw_covers_field_and_goals() {
    let (g, c) = (game(), SoccerConfig::default());
    let mut scene = Scene::default();
    g.draw(&mut scene);
    let [x0, y0, x1, y1] = scene.bounds;
    assert!(x0 <= -c.half_length - c.goal_depth && x1 >= c.half_length + c.goal_depth);
    assert!(y0 <= -c.half_width && y1 >= c.half_width);
    let discs = scene
        .shapes
        .iter()
        .filter(|s| matches!(s, crate::scene::Shape::Circle { .. }))
        .count();
    assert_eq!(discs, 5);
}

#[test]
fn potential_is_the_balls_progress_minus_the_distance_to_it() {
    let mut g = game();
    for p in 0..4 {
        let x = if p < 2 { -1.0 } else { 1.0 };
        g.set_player(p, v(x, 0.5 - (p % 2) as f32), v(0.0, 0.0), 0.0);
    }
    g.set_ball(v(0.0, 0.0), v(0.0, 0.0));
    let at_centre: Vec<f32> = (0..4).map(|p| g.potential(p)).collect();
    // Mirror-symmetric placement: every player is as far from the ball, nobody is ahead.
    for p in 1..4 {
        assert!((at_centre[p] - at_centre[0]).abs() < 1e-5, "{at_centre:?}");
    }
    // The ball 1.5 m toward side 1's goal: side 0 gains what side 1 loses (the progress term),
    // and teammates share it.
    g.set_ball(v(1.5, 0.0), v(0.0, 0.0));
    let l = g.config().half_length;
    let progress = |g: &Soccer, p: usize| {
        let d = (g.player_position(p) - g.ball_position()).length() / l;
        g.potential(p) + 0.5 * d
    };
    assert!((progress(&g, 0) - 0.5).abs() < 1e-5 && (progress(&g, 1) - 0.5).abs() < 1e-5);
    assert!((progress(&g, 2) + 0.5).abs() < 1e-5 && (progress(&g, 3) + 0.5).abs() < 1e-5);
    // Running to the ball raises one's own potential only.
    let before = (g.potential(0), g.potential(1));
    g.set_player(0, v(1.2, 0.0), v(0.0, 0.0), 0.0);
    assert!(g.potential(0) > before.0 + 0.3);
    assert!((g.potential(1) - before.1).abs() < 1e-6);
    // Other games have no potential.
    assert_eq!(crate::GameKind::Tennis.make().potential(0), 0.0);
}
