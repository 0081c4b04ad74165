//! [`GameDef`]: a game by name, open to games spac was not compiled with.
//!
//! A definition is the game's [`GameSpec`], a way to make instances, its scripted player when it
//! has one, and optionally its own batched stepping ([`VecEnv`]). Where it comes from:
//! - the five built-in games ([`GameKind`], `GameDef::from(GameKind::Tennis)`);
//! - a game registered at run time by the program that embeds spac ([`register`]): any type
//!   implementing [`Game`], under a name of its choice;
//! - an outside environment named by a URL (`grpc://HOST:PORT`), resolved by a scheme that a
//!   crate outside this one installs ([`register_scheme`]): this crate knows nothing of the
//!   network.
//!
//! [`GameDef::resolve`] turns a name into a definition, in that order: built-in names, registered
//! names, `SCHEME://…`.

use std::sync::{Arc, OnceLock, RwLock};

use crate::{Game, GameError, GameKind, GameSpec, Policy, VecEnv, VecGame};

/// The built-in games' version, raised whenever one of their rules, physics, rewards or
/// observations changes (the code digest experiments key runs by covers their code too).
pub const BUILTIN_VERSION: &str = "1";

/// Makes one instance of a game.
pub type MakeGame = dyn Fn() -> Box<dyn Game> + Send + Sync;
/// Makes one scripted player of a game.
pub type MakePolicy = dyn Fn() -> Box<dyn Policy> + Send + Sync;
/// Makes a game's own batched stepping: `(envs, seed, shaping)`.
pub type MakeVecEnv = dyn Fn(usize, u64, f32) -> Result<Box<dyn VecEnv>, GameError> + Send + Sync;
/// Resolves `SCHEME://REST` (the whole name is passed) into a definition.
pub type Resolver = dyn Fn(&str) -> Result<GameDef, GameError> + Send + Sync;

/// A game: its spec, its instances, its scripted player (if any). Cheap to clone.
#[derive(Clone)]
pub struct GameDef {
    inner: Arc<Inner>,
}

struct Inner {
    spec: GameSpec,
    kind: Option<GameKind>,
    mirrored: bool,
    version: String,
    make: Box<MakeGame>,
    scripted: Option<Box<MakePolicy>>,
    vec: Option<Box<MakeVecEnv>>,
}

impl std::fmt::Debug for GameDef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GameDef")
            .field("name", &self.name())
            .field("builtin", &self.inner.kind.is_some())
            .finish()
    }
}

impl std::fmt::Display for GameDef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl PartialEq for GameDef {
    /// Two definitions are the same game when their specs are equal.
    fn eq(&self, other: &Self) -> bool {
        self.inner.spec == other.inner.spec
    }
}

/// Builds a [`GameDef`] for a game of one's own ([`GameDef::builder`]).
pub struct GameDefBuilder {
    inner: Inner,
}

impl GameDefBuilder {
    /// The game's scripted player (a yardstick for evaluations; absent, evaluations that need
    /// one are refused with the reason).
    pub fn scripted(mut self, f: impl Fn() -> Box<dyn Policy> + Send + Sync + 'static) -> Self {
        self.inner.scripted = Some(Box::new(f));
        self
    }

    /// Whether the sides are mirror images, so that a policy may be copied from one side to the
    /// other (the paper's replacement of the loser by the winner). Default: true when both sides
    /// have the same shapes, which is what [`Game`] requires.
    pub fn mirrored(mut self, mirrored: bool) -> Self {
        self.inner.mirrored = mirrored;
        self
    }

    /// The game's version: change it whenever the game's rules, physics, rewards or
    /// observations change, so that experiments do not reuse runs trained on the old game
    /// (default: empty). An outside environment's is its server's identification.
    pub fn version(mut self, version: impl Into<String>) -> Self {
        self.inner.version = version.into();
        self
    }

    /// The game's own batched stepping, used by rollout workers instead of a [`VecGame`] of
    /// single instances (an outside environment steps all its instances in one message).
    pub fn vec_env(
        mut self,
        f: impl Fn(usize, u64, f32) -> Result<Box<dyn VecEnv>, GameError> + Send + Sync + 'static,
    ) -> Self {
        self.inner.vec = Some(Box::new(f));
        self
    }

    /// The definition.
    pub fn build(self) -> GameDef {
        GameDef {
            inner: Arc::new(self.inner),
        }
    }
}

impl GameDef {
    /// A definition of a game of one's own: `spec` (checked, see [`GameDef::check_spec`]) and
    /// how to make instances; the builder adds a scripted player and batched stepping.
    pub fn builder(
        spec: GameSpec,
        make: impl Fn() -> Box<dyn Game> + Send + Sync + 'static,
    ) -> Result<GameDefBuilder, GameError> {
        Self::check_spec(&spec)?;
        Ok(GameDefBuilder {
            inner: Inner {
                spec,
                kind: None,
                mirrored: true,
                version: String::new(),
                make: Box::new(make),
                scripted: None,
                vec: None,
            },
        })
    }

    /// What spac needs of a spec: a name, two sides of `players_per_side ≥ 1` players each,
    /// positive observation and action sizes, a joint action of at most
    /// [`crate::MAX_JOINT_ACTION`] values, a positive step limit and ordered, finite return
    /// bounds.
    pub fn check_spec(spec: &GameSpec) -> Result<(), GameError> {
        let bad = |message: String| GameError::Config {
            game: spec.name.clone(),
            message,
        };
        if spec.name.trim().is_empty() {
            return Err(bad("the game needs a name".into()));
        }
        if spec.players_per_side == 0 || spec.players != 2 * spec.players_per_side {
            return Err(bad(format!(
                "players ({}) must be twice players_per_side ({}), which must be at least 1",
                spec.players, spec.players_per_side
            )));
        }
        if spec.obs_dim == 0 || spec.action_dim == 0 {
            return Err(bad("observation and action sizes must be positive".into()));
        }
        if spec.joint_action_dim() > crate::MAX_JOINT_ACTION {
            return Err(bad(format!(
                "{} players x {} action values exceed the {} spac steps at once",
                spec.players,
                spec.action_dim,
                crate::MAX_JOINT_ACTION
            )));
        }
        if spec.max_steps == 0 {
            return Err(bad("max_steps must be positive".into()));
        }
        let [lo, hi] = spec.return_bounds;
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(bad(format!(
                "return bounds [{lo}, {hi}] must be finite and ordered"
            )));
        }
        Ok(())
    }

    /// The game's name.
    pub fn name(&self) -> &str {
        &self.inner.spec.name
    }

    /// The game's spec.
    pub fn spec(&self) -> &GameSpec {
        &self.inner.spec
    }

    /// The built-in game this is, if it is one.
    pub fn kind(&self) -> Option<GameKind> {
        self.inner.kind
    }

    /// Whether policies may be copied from one side to the other.
    pub fn mirrored(&self) -> bool {
        self.inner.mirrored
    }

    /// The game's version ([`GameDefBuilder::version`]; the built-in games' is
    /// [`BUILTIN_VERSION`]): part of what identifies a training run.
    pub fn version(&self) -> &str {
        &self.inner.version
    }

    /// Whether the game steps its environments itself ([`GameDefBuilder::vec_env`]: an
    /// outside environment's server), so that an episode waits on messages more than on this
    /// process's CPU (worth playing several at once).
    pub fn steps_elsewhere(&self) -> bool {
        self.inner.vec.is_some()
    }

    /// A new instance.
    pub fn make(&self) -> Box<dyn Game> {
        (self.inner.make)()
    }

    /// Whether the game has a scripted player.
    pub fn has_scripted(&self) -> bool {
        self.inner.scripted.is_some()
    }

    /// The game's scripted player, or why there is none.
    pub fn scripted(&self) -> Result<Box<dyn Policy>, GameError> {
        match &self.inner.scripted {
            Some(f) => Ok(f()),
            None => Err(GameError::NoScripted {
                game: self.name().to_string(),
            }),
        }
    }

    /// `envs` instances stepped together from `seed` with training rewards shaped by `shaping`
    /// ([`VecGame::with_shaping`]): the game's own batched stepping when it has one, otherwise
    /// a [`VecGame`].
    pub fn vec_env(
        &self,
        envs: usize,
        seed: u64,
        shaping: f32,
    ) -> Result<Box<dyn VecEnv>, GameError> {
        if envs == 0 {
            return Err(GameError::Config {
                game: self.name().to_string(),
                message: "envs must be at least 1".into(),
            });
        }
        match &self.inner.vec {
            Some(f) => f(envs, seed, shaping),
            None => Ok(Box::new(
                VecGame::new(envs, seed, || self.make()).with_shaping(shaping)?,
            )),
        }
    }

    /// Checks that `name` can be resolved without resolving it (no outside environment is
    /// asked): a built-in or registered game's name, or a URL of an installed scheme.
    pub fn check_name(name: &str) -> Result<(), GameError> {
        if name.parse::<GameKind>().is_ok() || read(registry()).iter().any(|d| d.name() == name) {
            return Ok(());
        }
        if let Some((scheme, rest)) = name.split_once("://") {
            if read(schemes()).iter().any(|(s, _)| s == scheme) && !rest.is_empty() {
                return Ok(());
            }
            return Err(GameError::UnknownGame {
                name: name.to_string(),
                valid: format!("{}; outside environments: {}", names(), scheme_list()),
            });
        }
        Err(GameError::UnknownGame {
            name: name.to_string(),
            valid: names(),
        })
    }

    /// The game called `name`: a built-in game, a registered one, or `SCHEME://…` through a
    /// registered scheme. Unknown names list what is available.
    pub fn resolve(name: &str) -> Result<GameDef, GameError> {
        if let Ok(k) = name.parse::<GameKind>() {
            return Ok(k.into());
        }
        if let Some(d) = read(registry()).iter().find(|d| d.name() == name) {
            return Ok(d.clone());
        }
        if let Some((scheme, _)) = name.split_once("://") {
            let resolver = read(schemes())
                .iter()
                .find(|(s, _)| s == scheme)
                .map(|(_, r)| Arc::clone(r));
            return match resolver {
                Some(r) => r(name),
                None => Err(GameError::UnknownGame {
                    name: name.to_string(),
                    valid: format!("{}; outside environments: {}", names(), scheme_list()),
                }),
            };
        }
        Err(GameError::UnknownGame {
            name: name.to_string(),
            valid: names(),
        })
    }
}

impl From<GameKind> for GameDef {
    fn from(k: GameKind) -> GameDef {
        let spec = k.spec();
        GameDef {
            inner: Arc::new(Inner {
                spec,
                kind: Some(k),
                mirrored: true,
                version: BUILTIN_VERSION.to_string(),
                make: Box::new(move || k.make()),
                scripted: Some(Box::new(move || k.scripted())),
                vec: None,
            }),
        }
    }
}

impl From<&GameDef> for GameDef {
    fn from(d: &GameDef) -> GameDef {
        d.clone()
    }
}

fn registry() -> &'static RwLock<Vec<GameDef>> {
    static R: OnceLock<RwLock<Vec<GameDef>>> = OnceLock::new();
    R.get_or_init(|| RwLock::new(Vec::new()))
}

type Schemes = Vec<(String, Arc<Resolver>)>;

fn schemes() -> &'static RwLock<Schemes> {
    static S: OnceLock<RwLock<Schemes>> = OnceLock::new();
    S.get_or_init(|| RwLock::new(Vec::new()))
}

fn read<T>(l: &RwLock<T>) -> std::sync::RwLockReadGuard<'_, T> {
    l.read().unwrap_or_else(|p| p.into_inner())
}

fn write<T>(l: &RwLock<T>) -> std::sync::RwLockWriteGuard<'_, T> {
    l.write().unwrap_or_else(|p| p.into_inner())
}

/// Every game known by name: the built-in games, then the registered ones.
pub fn all() -> Vec<GameDef> {
    let mut v: Vec<GameDef> = GameKind::ALL.into_iter().map(GameDef::from).collect();
    v.extend(read(registry()).iter().cloned());
    v
}

/// Every game [`GameDef::resolve`] knows by name, comma-separated: built-in, then registered.
pub fn names() -> String {
    let mut all: Vec<String> = GameKind::ALL.iter().map(|k| k.name().to_string()).collect();
    all.extend(read(registry()).iter().map(|d| d.name().to_string()));
    all.join(", ")
}

fn scheme_list() -> String {
    let s: Vec<String> = read(schemes())
        .iter()
        .map(|(s, _)| format!("{s}://…"))
        .collect();
    if s.is_empty() {
        "none in this program".into()
    } else {
        s.join(", ")
    }
}

/// Registers a game under its spec's name, for [`GameDef::resolve`] (and so for every `--game`
/// of a program that registers it before parsing its arguments). A name that is taken (a
/// built-in game's, a registered game's) or that looks like a URL is refused.
pub fn register(def: GameDef) -> Result<(), GameError> {
    let name = def.name().to_string();
    let taken = |why: &str| GameError::Config {
        game: name.clone(),
        message: format!("cannot register the game: {why}"),
    };
    if name.parse::<GameKind>().is_ok() {
        return Err(taken("a built-in game has that name"));
    }
    if name.contains("://") {
        return Err(taken("a game's name must not contain `://`"));
    }
    let mut r = write(registry());
    if r.iter().any(|d| d.name() == name) {
        return Err(taken("a game of that name is registered already"));
    }
    r.push(def);
    Ok(())
}

/// Installs the resolver of `SCHEME://…` names (replacing an earlier one of the same scheme).
pub fn register_scheme(
    scheme: &str,
    resolver: impl Fn(&str) -> Result<GameDef, GameError> + Send + Sync + 'static,
) {
    let mut s = write(schemes());
    s.retain(|(k, _)| k != scheme);
    s.push((scheme.to_string(), Arc::new(resolver)));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_names_resolve_to_their_kind_and_unknown_names_list_the_games() {
        for k in GameKind::ALL {
            let d = GameDef::resolve(k.name()).unwrap();
            assert_eq!((d.kind(), d.name()), (Some(k), k.name()));
            assert_eq!(d.spec(), &k.spec());
            assert!(d.has_scripted() && d.mirrored());
        }
        let e = GameDef::resolve("chess").unwrap_err().to_string();
        assert!(e.contains("chess") && e.contains("tennis"), "{e}");
        let e = GameDef::resolve("nope://x").unwrap_err().to_string();
        assert!(
            e.contains("nope://x") && e.contains("outside environments"),
            "{e}"
        );
    }

    #[test]
    fn a_registered_game_resolves_and_a_taken_or_bad_name_is_refused() {
        let mut spec = GameKind::Push.spec();
        spec.name = "push-copy-for-test".into();
        let def = GameDef::builder(spec.clone(), || GameKind::Push.make())
            .unwrap()
            .build();
        register(def).unwrap();
        let d = GameDef::resolve("push-copy-for-test").unwrap();
        assert_eq!((d.kind(), d.spec()), (None, &spec));
        assert!(!d.has_scripted());
        let e = d.scripted().err().unwrap().to_string();
        assert!(
            e.contains("push-copy-for-test") && e.contains("scripted"),
            "{e}"
        );
        assert!(names().contains("push-copy-for-test"));
        // Taken names.
        for name in ["push-copy-for-test", "tennis", "a://b"] {
            let mut s = spec.clone();
            s.name = name.into();
            let d = GameDef::builder(s, || GameKind::Push.make())
                .unwrap()
                .build();
            assert!(register(d).is_err(), "{name}");
        }
        // A spec spac cannot drive.
        let mut s = spec.clone();
        s.players = 3;
        assert!(GameDef::builder(s, || GameKind::Push.make()).is_err());
        let mut s = spec;
        s.return_bounds = [1.0, f32::NAN];
        assert!(GameDef::builder(s, || GameKind::Push.make()).is_err());
    }

    #[test]
    fn a_scheme_resolves_its_urls() {
        register_scheme("testscheme", |name| {
            let mut spec = GameKind::Pong.spec();
            spec.name = name.to_string();
            Ok(GameDef::builder(spec, || GameKind::Pong.make())?
                .mirrored(false)
                .build())
        });
        let d = GameDef::resolve("testscheme://somewhere:1").unwrap();
        assert_eq!(d.name(), "testscheme://somewhere:1");
        assert!(!d.mirrored());
        let mut v = d.vec_env(3, 1, 0.0).unwrap();
        assert_eq!(v.len(), 3);
        let _ = &mut v;
    }
}
