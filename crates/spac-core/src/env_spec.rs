//! [`EnvSpec`]: an environment as an outside environment server describes it
//! (`proto/spac/v1/env.proto`): its agents, which side and seat each plays, each agent's own
//! observation and action sizes and bounds (sides of any shape), the comprehensive state's size
//! and the episode's constants. Plain data; the wire conversion lives in `spac-proto`.

/// Per-element bounds of a vector (both empty: unbounded).
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Bounds {
    /// Lowest value of each element.
    pub low: Vec<f32>,
    /// Highest value of each element.
    pub high: Vec<f32>,
}

impl Bounds {
    /// Whether no bound is given.
    pub fn is_unbounded(&self) -> bool {
        self.low.is_empty() && self.high.is_empty()
    }
}

/// One agent of an outside environment.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AgentSpec {
    /// The environment's own name of the agent (`adversary_0`).
    pub name: String,
    /// The side it plays for (0 or 1).
    pub side: usize,
    /// Its seat within its side (0, 1, ...); teammates share their side's policy.
    pub seat: usize,
    /// Length of its observation.
    pub obs_dim: usize,
    /// Bounds of its observation (may be unbounded or infinite).
    pub obs_bounds: Bounds,
    /// Length of its action; on the wire every component lies in [-1, 1].
    pub action_dim: usize,
    /// The environment's own bounds of its action (finite), onto which [-1, 1] is mapped.
    pub action_bounds: Bounds,
}

/// An outside environment's spec: agents ordered side-major, seats ascending.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnvSpec {
    /// The environment's name (`mpe2.simple_push_v3:parallel_env`).
    pub name: String,
    /// Every agent, side 0's seats first.
    pub agents: Vec<AgentSpec>,
    /// Length of the state the server sends from the environment's `state()` (0: none).
    pub state_dim: usize,
    /// Steps after which an episode is truncated.
    pub max_steps: u32,
    /// Lowest and highest episode return of one agent.
    pub return_bounds: [f32; 2],
    /// The sides are mirror images (policies may be copied across).
    pub mirrored: bool,
    /// Names of the per-step event counters.
    pub events: Vec<String>,
}

impl EnvSpec {
    /// Checks what the rest of spac relies on: two sides with at least one agent each, agents
    /// side-major with seats 0, 1, ... per side, positive sizes, bounds of the stated length
    /// (finite and ordered for actions), a positive episode limit and ordered return bounds.
    pub fn validate(&self) -> Result<(), String> {
        if self.agents.is_empty() {
            return Err("the environment has no agent".into());
        }
        let mut expect = (0usize, 0usize);
        for a in &self.agents {
            let at = format!("agent `{}`", a.name);
            if a.side > 1 {
                return Err(format!("{at}: side {} (sides are 0 and 1)", a.side));
            }
            if a.side != expect.0 {
                if a.side == expect.0 + 1 {
                    expect = (a.side, 0);
                } else {
                    return Err(format!("{at}: agents must be ordered side-major"));
                }
            }
            if a.seat != expect.1 {
                return Err(format!(
                    "{at}: seat {} where seat {} of side {} was expected",
                    a.seat, expect.1, a.side
                ));
            }
            expect.1 += 1;
            if a.obs_dim == 0 || a.action_dim == 0 {
                return Err(format!(
                    "{at}: observation and action sizes must be positive"
                ));
            }
            check_bounds(&a.obs_bounds, a.obs_dim, &at, "observation", false)?;
            check_bounds(&a.action_bounds, a.action_dim, &at, "action", true)?;
            if a.action_bounds.is_unbounded() {
                return Err(format!("{at}: action bounds are required"));
            }
        }
        if self.agents_of(0).is_empty() || self.agents_of(1).is_empty() {
            return Err("each side needs at least one agent".into());
        }
        if self.max_steps == 0 {
            return Err("max_steps must be positive".into());
        }
        let [lo, hi] = self.return_bounds;
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(format!(
                "return bounds must be finite and ordered, got [{lo}, {hi}]"
            ));
        }
        Ok(())
    }

    /// The agents of `side`, seats ascending.
    pub fn agents_of(&self, side: usize) -> &[AgentSpec] {
        let start = self.agents.iter().position(|a| a.side == side);
        match start {
            Some(s) => {
                let n = self.agents[s..]
                    .iter()
                    .take_while(|a| a.side == side)
                    .count();
                &self.agents[s..s + n]
            }
            None => &[],
        }
    }

    /// Whether both sides have the same number of agents with the same sizes seat by seat
    /// (the built-in games' layout: one policy could play either side).
    pub fn same_shapes(&self) -> bool {
        let shape = |s| {
            self.agents_of(s)
                .iter()
                .map(|a| (a.obs_dim, a.action_dim))
                .collect::<Vec<_>>()
        };
        shape(0) == shape(1)
    }

    /// The first way `other` differs from `self`, in words (`None`: identical), e.g. to refuse a
    /// server that comes back after a restart with another environment.
    pub fn difference(&self, other: &EnvSpec) -> Option<String> {
        if self == other {
            return None;
        }
        if self.name != other.name {
            return Some(format!("name `{}` became `{}`", self.name, other.name));
        }
        if self.agents.len() != other.agents.len() {
            return Some(format!(
                "{} agents became {}",
                self.agents.len(),
                other.agents.len()
            ));
        }
        for (a, b) in self.agents.iter().zip(&other.agents) {
            if a != b {
                return Some(format!(
                    "agent `{}` (side {}, obs {}, action {}) became `{}` (side {}, obs {}, action {}) or changed its bounds",
                    a.name,
                    a.side,
                    a.obs_dim,
                    a.action_dim,
                    b.name,
                    b.side,
                    b.obs_dim,
                    b.action_dim
                ));
            }
        }
        Some(format!(
            "state {} / max_steps {} / returns {:?} / mirrored {} became {} / {} / {:?} / {}",
            self.state_dim,
            self.max_steps,
            self.return_bounds,
            self.mirrored,
            other.state_dim,
            other.max_steps,
            other.return_bounds,
            other.mirrored
        ))
    }
}

fn check_bounds(b: &Bounds, dim: usize, at: &str, what: &str, finite: bool) -> Result<(), String> {
    if b.is_unbounded() {
        return Ok(());
    }
    if b.low.len() != dim || b.high.len() != dim {
        return Err(format!(
            "{at}: {what} bounds of {}/{} values for {dim} elements",
            b.low.len(),
            b.high.len()
        ));
    }
    for (i, (l, h)) in b.low.iter().zip(&b.high).enumerate() {
        if l.is_nan() || h.is_nan() || l > h || (finite && !(l.is_finite() && h.is_finite())) {
            return Err(format!("{at}: {what} bounds of element {i} are [{l}, {h}]"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn agent(name: &str, side: usize, seat: usize, obs: usize) -> AgentSpec {
        AgentSpec {
            name: name.into(),
            side,
            seat,
            obs_dim: obs,
            obs_bounds: Bounds::default(),
            action_dim: 2,
            action_bounds: Bounds {
                low: vec![0.0; 2],
                high: vec![1.0; 2],
            },
        }
    }

    fn spec(agents: Vec<AgentSpec>) -> EnvSpec {
        EnvSpec {
            name: "t".into(),
            agents,
            state_dim: 0,
            max_steps: 25,
            return_bounds: [-10.0, 10.0],
            mirrored: false,
            events: vec![],
        }
    }

    #[test]
    fn one_against_two_is_valid_and_sides_are_found() {
        let s = spec(vec![
            agent("a", 0, 0, 8),
            agent("b", 1, 0, 10),
            agent("c", 1, 1, 10),
        ]);
        s.validate().unwrap();
        assert_eq!(s.agents_of(0).len(), 1);
        assert_eq!(
            s.agents_of(1)
                .iter()
                .map(|a| &a.name[..])
                .collect::<Vec<_>>(),
            ["b", "c"]
        );
        assert!(!s.same_shapes());
        let m = spec(vec![agent("a", 0, 0, 8), agent("b", 1, 0, 8)]);
        assert!(m.same_shapes());
    }

    #[test]
    fn bad_specs_are_refused_naming_the_agent() {
        let cases = [
            (spec(vec![agent("a", 0, 0, 8)]), "each side"),
            (
                spec(vec![agent("a", 1, 0, 8), agent("b", 0, 0, 8)]),
                "side-major",
            ),
            (
                spec(vec![agent("a", 0, 1, 8), agent("b", 1, 0, 8)]),
                "agent `a`: seat 1",
            ),
            (
                spec(vec![agent("a", 0, 0, 0), agent("b", 1, 0, 8)]),
                "positive",
            ),
            (
                spec(vec![agent("a", 0, 0, 8), agent("b", 2, 0, 8)]),
                "sides are 0 and 1",
            ),
        ];
        for (s, want) in cases {
            let e = s.validate().unwrap_err();
            assert!(e.contains(want), "{e} lacks {want}");
        }
        let mut s = spec(vec![agent("a", 0, 0, 8), agent("b", 1, 0, 8)]);
        s.agents[1].action_bounds.high[1] = f32::INFINITY;
        assert!(
            s.validate()
                .unwrap_err()
                .contains("agent `b`: action bounds of element 1")
        );
        s.agents[1].action_bounds = Bounds::default();
        assert!(s.validate().unwrap_err().contains("required"));
        let mut s = spec(vec![agent("a", 0, 0, 8), agent("b", 1, 0, 8)]);
        s.return_bounds = [1.0, 1.0];
        assert!(s.validate().unwrap_err().contains("return bounds"));
    }

    #[test]
    fn differences_are_described() {
        let a = spec(vec![agent("a", 0, 0, 8), agent("b", 1, 0, 8)]);
        assert_eq!(a.difference(&a.clone()), None);
        let mut b = a.clone();
        b.agents[1].obs_dim = 9;
        assert!(a.difference(&b).unwrap().contains("agent `b`"));
        let mut c = a.clone();
        c.max_steps = 50;
        assert!(a.difference(&c).unwrap().contains("max_steps 25"));
    }
}
