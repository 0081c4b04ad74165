//! # spac-bridge: outside environments over the environment protocol
//!
//! A game need not be compiled into spac: any process that serves `spac.v1.Environment`
//! (`proto/spac/v1/env.proto`) — a PettingZoo environment through the `spac-env-server` Python
//! package, a Unity or Godot game, a simulation in any language — can be stepped by a rollout
//! worker. [`RemoteEnvs`] is that worker's side: it connects, checks the server's protocol
//! version and spec ([`spac_core::EnvSpec`]: sides of any shape), opens N environments with
//! seeds derived from one run seed, and steps them in lockstep from a plain thread (it owns a
//! small single-threaded I/O runtime, so the caller need not be async), with every reply checked
//! (shapes, NaN, episode ends, return bounds) before anything reaches the caller's buffers.
//!
//! A server that goes away mid-episode is reconnected with exponential backoff; the episodes in
//! progress are dropped and nothing of the half-finished step is returned
//! ([`Stepped::Restarted`]). A server that comes back with another spec is refused
//! ([`BridgeError::SpecChanged`]), as is one of another protocol version.
//!
//! The rest of spac sees an outside environment as a game ([`game::resolve`] makes a
//! [`spac_env::GameDef`] of `grpc://HOST:PORT`, [`game::install`] makes every `--game` accept
//! such names): [`RemoteVec`] steps N environments for a rollout worker, [`RemoteGame`] plays one
//! episode per session for evaluations, and [`Layout`] carries sides of any shape in spac's
//! uniform view (padded observations and actions, phantom seats for a smaller side).
//!
//! # Layout
//! - [`remote`]: [`RemoteEnvs`], [`Options`], [`Stepped`], [`RemoteEpisode`];
//! - [`game`]: [`RemoteVec`], [`RemoteGame`], [`resolve`], [`install`];
//! - [`layout`]: [`Layout`], the uniform view of sides of any shape;
//! - [`error`]: [`BridgeError`], every variant naming the server's address.

pub mod error;
pub mod game;
pub mod layout;
pub mod remote;

pub use error::BridgeError;
pub use game::{RemoteGame, RemoteVec, install, resolve, resolve_with};
pub use layout::Layout;
pub use remote::{Options, RemoteEnvs, RemoteEpisode, Stepped};
