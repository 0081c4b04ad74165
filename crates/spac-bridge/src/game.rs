//! An outside environment as a spac game: [`RemoteVec`] (N environments in one session, what a
//! rollout worker steps), [`RemoteGame`] (one environment, one session per episode, for
//! evaluations, rating games and PK, whose episodes must be reproducible from their own seeds)
//! and [`resolve`], which makes a [`GameDef`] of a server's address so that every `--game` (and
//! `--env`) of spac accepts `grpc://HOST:PORT`.

use spac_env::{
    EpisodeSummary, Events, FinishedEpisode, Game, GameDef, GameError, GameSpec, Progress, Scene,
    Status, StepInfo, VecEnv, VecStep,
};

use crate::BridgeError;
use spac_env::error::check_len;

use crate::layout::Layout;
use crate::remote::{Options, RemoteEnvs, Stepped};

fn env_error(name: &str, e: BridgeError) -> GameError {
    GameError::Env {
        game: name.to_string(),
        message: e.to_string(),
    }
}

/// The definition of the environment served at `name` (`grpc://HOST:PORT`): one handshake
/// now (the spec), sessions later. Its sides count as mirror images only when the server says
/// so and their shapes agree.
pub fn resolve(name: &str) -> Result<GameDef, GameError> {
    resolve_with(name, Options::default())
}

/// [`resolve`] with connection options.
pub fn resolve_with(name: &str, opts: Options) -> Result<GameDef, GameError> {
    let probe = RemoteEnvs::connect(name, 1, 0, opts.clone()).map_err(|e| env_error(name, e))?;
    let layout = layout_of(&probe)?;
    let mirrored = probe.spec().mirrored && layout.same_shapes();
    // Who serves it (package, version, environment): what a run trained on it depends on.
    let version = probe.server().to_string();
    drop(probe);
    let spec = layout.spec().clone();
    let (l1, l2, o1, o2) = (layout.clone(), layout, opts.clone(), opts);
    let (n1, n2) = (name.to_string(), name.to_string());
    Ok(GameDef::builder(spec, move || {
        Box::new(RemoteGame::new(&n1, l1.clone(), o1.clone())) as Box<dyn Game>
    })?
    .mirrored(mirrored)
    .version(version)
    .vec_env(move |envs, seed, shaping| {
        if shaping != 0.0 {
            return Err(GameError::Config {
                game: n2.clone(),
                message: "reward shaping needs the game's potential, which an outside environment does not send; set shaping = 0".into(),
            });
        }
        Ok(Box::new(RemoteVec::connect(&n2, l2.clone(), envs, seed, o2.clone())?) as Box<dyn VecEnv>)
    })
    .build())
}

/// The uniform view of a session's environments (with the server's state when it sends one).
fn layout_of(r: &RemoteEnvs) -> Result<Layout, GameError> {
    let extra = if r.has_state() { r.spec().state_dim } else { 0 };
    Layout::new(r.spec(), extra)
}

/// Installs `grpc://…` as a game name scheme ([`spac_env::def::register_scheme`]).
pub fn install() {
    spac_env::def::register_scheme("grpc", resolve);
}

/// N environments of one server in one session, in spac's uniform view ([`Layout`]).
pub struct RemoteVec {
    remote: RemoteEnvs,
    layout: Layout,
    finished: Vec<FinishedEpisode>,
    episodes: Vec<u64>,
    actions: Vec<f32>,
}

impl std::fmt::Debug for RemoteVec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RemoteVec")
            .field("remote", &self.remote)
            .finish()
    }
}

impl RemoteVec {
    /// Opens `envs` environments of the server at `name`, seeded from `seed`.
    pub fn connect(
        name: &str,
        layout: Layout,
        envs: usize,
        seed: u64,
        opts: Options,
    ) -> Result<RemoteVec, GameError> {
        let remote = RemoteEnvs::connect(name, envs, seed, opts).map_err(|e| env_error(name, e))?;
        let here = layout_of(&remote)?;
        if here != layout {
            return Err(GameError::Env {
                game: name.to_string(),
                message: "the server's spec differs from the one this run started with".into(),
            });
        }
        Ok(RemoteVec {
            actions: vec![0.0; envs * remote.action_row()],
            finished: Vec::with_capacity(envs),
            episodes: vec![0; envs],
            remote,
            layout,
        })
    }

    /// The underlying session.
    pub fn remote(&self) -> &RemoteEnvs {
        &self.remote
    }

    fn write(&self, rows: &[f32], states: &[f32], obs: &mut [f32], state: &mut [f32], env: usize) {
        let s = self.layout.spec();
        let (od, sd) = (s.players * s.obs_dim, 2 * s.state_dim());
        let (ro, rs) = (self.remote.obs_row(), self.layout.spec().extra_state_dim);
        let o = &mut obs[env * od..(env + 1) * od];
        self.layout.obs_into(&rows[env * ro..(env + 1) * ro], o);
        let st = if rs > 0 {
            &states[env * rs..(env + 1) * rs]
        } else {
            &[][..]
        };
        self.layout
            .state_into(o, st, &mut state[env * sd..(env + 1) * sd]);
    }
}

impl VecEnv for RemoteVec {
    fn spec(&self) -> &GameSpec {
        self.layout.spec()
    }

    fn len(&self) -> usize {
        self.remote.envs()
    }

    fn observe(&self, obs: &mut [f32], state: &mut [f32]) -> Result<(), GameError> {
        let s = self.layout.spec();
        let n = self.len();
        check_len("obs", obs.len(), n * s.players * s.obs_dim)?;
        check_len("state", state.len(), n * 2 * s.state_dim())?;
        for i in 0..n {
            self.write(self.remote.obs(), self.remote.state(), obs, state, i);
        }
        Ok(())
    }

    fn step(&mut self, actions: &[f32], out: VecStep<'_>) -> Result<Progress, GameError> {
        let s = self.layout.spec();
        let n = self.len();
        let (pad, row) = (s.joint_action_dim(), self.remote.action_row());
        check_len("actions", actions.len(), n * pad)?;
        check_len("obs", out.obs.len(), n * s.players * s.obs_dim)?;
        check_len("final_obs", out.final_obs.len(), n * s.players * s.obs_dim)?;
        check_len("state", out.state.len(), n * 2 * s.state_dim())?;
        check_len("final_state", out.final_state.len(), n * 2 * s.state_dim())?;
        check_len("rewards", out.rewards.len(), n * s.players)?;
        for i in 0..n {
            s.check_actions(&actions[i * pad..(i + 1) * pad])?;
            self.layout.actions_into(
                &actions[i * pad..(i + 1) * pad],
                &mut self.actions[i * row..(i + 1) * row],
            );
        }
        self.finished.clear();
        match self
            .remote
            .step(&self.actions)
            .map_err(|e| env_error(&s.name, e))?
        {
            Stepped::Restarted { .. } => return Ok(Progress::Restarted),
            Stepped::Step => {}
        }
        let agents = self.remote.spec().agents.len();
        for i in 0..n {
            self.write(
                self.remote.obs(),
                self.remote.state(),
                out.obs,
                out.state,
                i,
            );
            self.layout.rewards_into(
                &self.remote.rewards()[i * agents..(i + 1) * agents],
                &mut out.rewards[i * s.players..(i + 1) * s.players],
            );
            out.terminated[i] = self.remote.terminated()[i];
            out.truncated[i] = self.remote.truncated()[i];
            out.events[i] = Events::default();
        }
        for f in self.remote.finished() {
            let i = f.env;
            self.write(
                self.remote.final_obs(),
                self.remote.final_state(),
                out.final_obs,
                out.final_state,
                i,
            );
            self.finished.push(FinishedEpisode {
                env: i,
                episode: self.episodes[i],
                summary: EpisodeSummary {
                    returns: self.layout.side_means(&f.returns),
                    length: f.length,
                    events: Events::default(),
                    terminated: f.terminated,
                },
            });
            self.episodes[i] += 1;
        }
        Ok(Progress::Stepped)
    }

    fn finished(&self) -> &[FinishedEpisode] {
        &self.finished
    }
}

/// One environment of a server as a [`Game`]: each episode is a session of its own, opened by
/// [`Game::try_reset`] with the episode's seed, so an episode is reproducible from its seed
/// alone. Failures come back through [`Game::try_reset`] and [`Game::try_advance`] (which
/// [`spac_env::play_episode`] uses); the infallible [`Game::reset`] and [`Game::advance`] end the
/// episode on a failure and keep the error for [`RemoteGame::take_error`].
pub struct RemoteGame {
    name: String,
    layout: Layout,
    opts: Options,
    session: Option<RemoteEnvs>,
    obs: Vec<f32>,
    state: Vec<f32>,
    elapsed: u32,
    actions: Vec<f32>,
    error: Option<GameError>,
}

impl RemoteGame {
    /// A game of the server at `name` (nothing is opened until the first reset).
    pub fn new(name: &str, layout: Layout, opts: Options) -> RemoteGame {
        let s = layout.spec();
        RemoteGame {
            name: name.to_string(),
            obs: vec![0.0; s.players * s.obs_dim],
            state: vec![0.0; 2 * s.state_dim()],
            actions: Vec::new(),
            layout,
            opts,
            session: None,
            elapsed: 0,
            error: None,
        }
    }

    /// The failure an infallible [`Game::reset`] or [`Game::advance`] met, if any.
    pub fn take_error(&mut self) -> Option<GameError> {
        self.error.take()
    }

    fn refresh(&mut self, finals: bool) {
        let Some(r) = &self.session else { return };
        let (rows, states) = if finals {
            (r.final_obs(), r.final_state())
        } else {
            (r.obs(), r.state())
        };
        let rs = self.layout.spec().extra_state_dim;
        self.layout.obs_into(&rows[..r.obs_row()], &mut self.obs);
        let st = if rs > 0 { &states[..rs] } else { &[][..] };
        self.layout.state_into(&self.obs, st, &mut self.state);
    }
}

impl Game for RemoteGame {
    fn spec(&self) -> &GameSpec {
        self.layout.spec()
    }

    fn reset(&mut self, seed: u64) {
        if let Err(e) = self.try_reset(seed) {
            tracing::warn!(error = %e, "outside environment failed to start an episode");
            self.error = Some(e);
        }
    }

    fn try_reset(&mut self, seed: u64) -> Result<(), GameError> {
        self.elapsed = 0;
        match &mut self.session {
            Some(r) => r.reopen(seed).map_err(|e| env_error(&self.name, e))?,
            None => {
                let r = RemoteEnvs::connect(&self.name, 1, seed, self.opts.clone())
                    .map_err(|e| env_error(&self.name, e))?;
                self.actions = vec![0.0; r.action_row()];
                self.session = Some(r);
            }
        }
        self.refresh(false);
        Ok(())
    }

    fn advance(&mut self, actions: &[f32], rewards: &mut [f32]) -> StepInfo {
        match self.try_advance(actions, rewards) {
            Ok(info) => info,
            Err(e) => {
                tracing::warn!(error = %e, "outside environment failed mid-episode; the episode ends");
                self.error = Some(e);
                rewards.fill(0.0);
                StepInfo {
                    status: Status {
                        terminated: true,
                        truncated: false,
                    },
                    events: Events::default(),
                }
            }
        }
    }

    fn try_advance(&mut self, actions: &[f32], rewards: &mut [f32]) -> Result<StepInfo, GameError> {
        let Some(r) = &mut self.session else {
            return Err(GameError::Env {
                game: self.name.clone(),
                message: "stepped before the first reset".into(),
            });
        };
        self.layout.actions_into(actions, &mut self.actions);
        match r
            .step(&self.actions)
            .map_err(|e| env_error(&self.name, e))?
        {
            Stepped::Restarted { .. } => {
                return Err(GameError::Env {
                    game: self.name.clone(),
                    message: "the server restarted mid-episode; the episode is lost".into(),
                });
            }
            Stepped::Step => {}
        }
        let agents = r.spec().agents.len();
        self.layout.rewards_into(&r.rewards()[..agents], rewards);
        let status = Status {
            terminated: r.terminated()[0],
            truncated: r.truncated()[0],
        };
        self.elapsed += 1;
        // After an episode's end the server has reset: show its last observation.
        self.refresh(status.done());
        Ok(StepInfo {
            status,
            events: Events::default(),
        })
    }

    fn observe(&self, player: usize, out: &mut [f32]) {
        let d = self.layout.spec().obs_dim;
        out.copy_from_slice(&self.obs[player * d..(player + 1) * d]);
    }

    fn extra_state(&self, side: usize, out: &mut [f32]) {
        let sd = self.layout.spec().state_dim();
        let e = self.layout.spec().extra_state_dim;
        out.copy_from_slice(&self.state[side * sd + sd - e..(side + 1) * sd]);
    }

    /// Outside environments are not mirrored by spac: a no-op.
    fn mirror(&mut self) {}

    fn elapsed(&self) -> u32 {
        self.elapsed
    }

    /// Outside environments draw themselves (if at all): nothing.
    fn draw(&self, _scene: &mut Scene) {}
}
