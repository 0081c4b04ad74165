//! The session's life: connecting with backoff, the handshake (version and spec checks), opening
//! N environments, and one request-reply exchange.

use spac_proto::env::{ENV_PROTOCOL_VERSION, spec_from_wire};
use spac_proto::{ProtoError, v1, v1::env_reply, v1::env_request};
use tokio::sync::mpsc;

use super::{Link, RemoteEnvs, seed_of};
use crate::error::{BridgeError, is_transport};

impl RemoteEnvs {
    /// Runs `f` until it succeeds, the error is not a lost server, or the attempts are spent
    /// (waiting with exponential backoff in between). Returns the attempts it took.
    pub(super) fn retrying(
        &mut self,
        mut f: impl FnMut(&mut Self) -> Result<(), BridgeError>,
    ) -> Result<u32, BridgeError> {
        let mut wait = self.opts.first_backoff;
        let attempts = self.opts.attempts.max(1);
        let mut last = String::new();
        for attempt in 1..=attempts {
            match f(self) {
                Ok(()) => return Ok(attempt),
                Err(BridgeError::Unreachable { last: why, .. }) => {
                    last = why;
                    if attempt < attempts {
                        tracing::warn!(
                            addr = %self.addr,
                            attempt,
                            error = %last,
                            "environment server unreachable; retrying in {wait:?}"
                        );
                        std::thread::sleep(wait);
                        wait = (wait * 2).min(self.opts.max_backoff);
                    }
                }
                Err(e) => return Err(e),
            }
        }
        Err(BridgeError::Unreachable {
            addr: self.addr.clone(),
            attempts,
            last,
        })
    }

    pub(super) fn status(&self, s: tonic::Status) -> BridgeError {
        if is_transport(s.code()) {
            self.lost(format!("{:?}: {}", s.code(), s.message()))
        } else {
            BridgeError::Refused {
                addr: self.addr.clone(),
                code: s.code(),
                message: s.message().to_string(),
            }
        }
    }

    pub(super) fn lost(&self, why: String) -> BridgeError {
        BridgeError::Unreachable {
            addr: self.addr.clone(),
            attempts: 1,
            last: why,
        }
    }

    pub(super) fn malformed(&self, source: ProtoError) -> BridgeError {
        BridgeError::Malformed {
            addr: self.addr.clone(),
            source,
        }
    }

    /// Asks the server for its version and spec; the first time the spec is taken, later it
    /// must be unchanged.
    pub(super) fn handshake(&mut self, first: bool) -> Result<(), BridgeError> {
        let req = v1::HandshakeRequest {
            protocol_version: ENV_PROTOCOL_VERSION,
            client: self.opts.client.clone(),
        };
        let mut client = self.client.clone();
        let timeout = self.opts.reply_timeout;
        let reply = self
            .rt
            .block_on(async { tokio::time::timeout(timeout, client.handshake(req)).await });
        let reply = match reply {
            Err(_) => return Err(self.lost("no handshake reply in time".into())),
            Ok(Err(s)) => return Err(self.status(s)),
            Ok(Ok(r)) => r.into_inner(),
        };
        if reply.protocol_version != ENV_PROTOCOL_VERSION {
            return Err(BridgeError::Version {
                addr: self.addr.clone(),
                server: reply.server,
                theirs: reply.protocol_version,
                ours: ENV_PROTOCOL_VERSION,
            });
        }
        let wire = reply.spec.ok_or_else(|| {
            self.malformed(ProtoError::EnvSpec("the handshake carries no spec".into()))
        })?;
        let spec = spec_from_wire(&wire).map_err(|e| self.malformed(e))?;
        let has_state = reply.capabilities.iter().any(|c| c == "state") && spec.state_dim > 0;
        self.can_reset = reply.capabilities.iter().any(|c| c == "reset");
        if first {
            if reply.max_envs != 0 && self.envs > reply.max_envs as usize {
                return Err(BridgeError::Request {
                    addr: self.addr.clone(),
                    message: format!(
                        "{} environments asked, the server opens at most {}",
                        self.envs, reply.max_envs
                    ),
                });
            }
            self.spec = spec;
            self.has_state = has_state;
            self.server = reply.server;
            tracing::info!(addr = %self.addr, server = %self.server, agents = self.spec.agents.len(), "environment server connected");
        } else if let Some(difference) = self.spec.difference(&spec) {
            return Err(BridgeError::SpecChanged {
                addr: self.addr.clone(),
                difference,
            });
        } else if has_state != self.has_state {
            return Err(BridgeError::SpecChanged {
                addr: self.addr.clone(),
                difference: "the `state` capability changed".into(),
            });
        }
        Ok(())
    }

    /// Opens a session of `envs` environments and reads their first observations.
    pub(super) fn open(&mut self) -> Result<(), BridgeError> {
        self.link = None;
        let seeds = (0..self.envs as u64)
            .map(|i| seed_of(self.seed, self.sessions, i))
            .collect();
        let (tx, rx) = mpsc::channel(2);
        let open = v1::EnvRequest {
            kind: Some(env_request::Kind::Open(v1::Open {
                envs: self.envs as u32,
                seeds,
            })),
        };
        let mut client = self.client.clone();
        let timeout = self.opts.reply_timeout;
        let started = self.rt.block_on(async {
            tx.send(open).await.ok();
            let stream = tokio_stream::wrappers::ReceiverStream::new(rx);
            tokio::time::timeout(timeout, client.session(stream)).await
        });
        let mut stream = match started {
            Err(_) => return Err(self.lost("no session reply in time".into())),
            Ok(Err(s)) => return Err(self.status(s)),
            Ok(Ok(r)) => r.into_inner(),
        };
        let first = self.next_reply(&mut stream)?;
        let Some(env_reply::Kind::Opened(o)) = first.kind else {
            return Err(self.malformed(ProtoError::EnvSpec(
                "the reply to `open` is not the first observations".into(),
            )));
        };
        self.read_obs(&o.observations, o.state.as_ref())
            .map_err(|e| self.malformed(e))?;
        self.commit_obs();
        self.link = Some(Link { tx, rx: stream });
        self.sessions += 1;
        Ok(())
    }

    /// Starts the open session's environments again on the seeds a new session would get
    /// (`EnvRequest.reset`), reading their first observations.
    pub(super) fn reset(&mut self) -> Result<(), BridgeError> {
        let Some(mut link) = self.link.take() else {
            return Err(self.lost("no open session".into()));
        };
        let seeds = (0..self.envs as u64)
            .map(|i| seed_of(self.seed, self.sessions, i))
            .collect();
        let req = v1::EnvRequest {
            kind: Some(env_request::Kind::Reset(v1::Reset { seeds })),
        };
        if self.rt.block_on(link.tx.send(req)).is_err() {
            return Err(self.lost("the session's request stream closed".into()));
        }
        let reply = self.next_reply(&mut link.rx)?;
        let Some(env_reply::Kind::Opened(o)) = reply.kind else {
            return Err(self.malformed(ProtoError::EnvSpec(
                "the reply to `reset` is not the first observations".into(),
            )));
        };
        self.read_obs(&o.observations, o.state.as_ref())
            .map_err(|e| self.malformed(e))?;
        self.commit_obs();
        self.link = Some(link);
        self.sessions += 1;
        Ok(())
    }

    pub(super) fn next_reply(
        &self,
        stream: &mut tonic::Streaming<v1::EnvReply>,
    ) -> Result<v1::EnvReply, BridgeError> {
        let timeout = self.opts.reply_timeout;
        match self
            .rt
            .block_on(async { tokio::time::timeout(timeout, stream.message()).await })
        {
            Err(_) => Err(self.lost(format!("no reply within {timeout:?}"))),
            Ok(Err(s)) => Err(self.status(s)),
            Ok(Ok(None)) => Err(self.lost("the server closed the session".into())),
            Ok(Ok(Some(r))) => Ok(r),
        }
    }

    pub(super) fn exchange(&mut self, req: v1::EnvRequest) -> Result<(), BridgeError> {
        let Some(mut link) = self.link.take() else {
            return Err(self.lost("no open session".into()));
        };
        let sent = self.rt.block_on(link.tx.send(req));
        if sent.is_err() {
            return Err(self.lost("the session's request stream closed".into()));
        }
        let reply = self.next_reply(&mut link.rx)?;
        let Some(env_reply::Kind::Step(r)) = reply.kind else {
            return Err(self.malformed(ProtoError::EnvSpec(
                "the reply to `step` is not a step result".into(),
            )));
        };
        self.absorb(&r).map_err(|e| self.malformed(e))?;
        self.link = Some(link);
        Ok(())
    }
}
