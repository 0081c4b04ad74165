//! A thin layer over rapier2d shared by the games: tuned integration parameters, an
//! allocation-light reset to a pristine template, and contact queries.

use rapier2d::prelude::*;

/// Integration parameters tuned for small 2-D game scenes: `iterations` solver iterations
/// (rapier's default is 4; these scenes have a handful of contacts), no contact clustering
/// (3-D only), CCD off unless a game turns it on.
pub(crate) fn fast_params(dt: f32, iterations: usize) -> IntegrationParameters {
    IntegrationParameters {
        dt,
        min_ccd_dt: dt / 100.0,
        num_solver_iterations: iterations,
        num_internal_pgs_iterations: 1,
        num_internal_stabilization_iterations: 1,
        max_ccd_substeps: 0,
        ..IntegrationParameters::default()
    }
}

/// The cloneable part of a rapier world: everything a step changes.
#[derive(Clone)]
struct State {
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    bodies: RigidBodySet,
    colliders: ColliderSet,
}

/// A rapier world with a pristine copy of its initial state.
///
/// Games build their scene once, call [`World::seal`], and on every reset call
/// [`World::restore`]: the bodies, colliders and contact caches go back to the sealed state, so
/// an episode's trajectory depends only on its seed and actions, never on earlier episodes
/// (rapier warm-starts contacts from the previous step's impulses).
pub(crate) struct World {
    pub(crate) inner: PhysicsWorld,
    template: Option<State>,
}

impl World {
    /// An empty world with the given gravity and integration parameters.
    pub(crate) fn new(gravity: Vector, params: IntegrationParameters) -> Self {
        let mut inner = PhysicsWorld::new();
        inner.gravity = gravity;
        inner.integration_parameters = params;
        World {
            inner,
            template: None,
        }
    }

    /// Inserts a body with one collider.
    pub(crate) fn insert(
        &mut self,
        body: impl Into<RigidBody>,
        collider: impl Into<Collider>,
    ) -> (RigidBodyHandle, ColliderHandle) {
        self.inner.insert(body, collider)
    }

    /// Inserts a collider attached to no body (walls, goals, ground).
    pub(crate) fn insert_static(&mut self, collider: impl Into<Collider>) -> ColliderHandle {
        self.inner.colliders.insert(collider)
    }

    /// Records the current state as the one [`World::restore`] returns to.
    pub(crate) fn seal(&mut self) {
        // One collision pass so the template's broad phase already knows every collider.
        self.inner.detect_collisions(&(), &());
        let w = &self.inner;
        self.template = Some(State {
            islands: w.islands.clone(),
            broad_phase: w.broad_phase.clone(),
            narrow_phase: w.narrow_phase.clone(),
            bodies: w.bodies.clone(),
            colliders: w.colliders.clone(),
        });
    }

    /// Returns bodies, colliders and contact caches to the sealed state.
    pub(crate) fn restore(&mut self) {
        let Some(t) = &self.template else { return };
        let w = &mut self.inner;
        w.islands.clone_from(&t.islands);
        w.broad_phase.clone_from(&t.broad_phase);
        w.narrow_phase.clone_from(&t.narrow_phase);
        w.bodies.clone_from(&t.bodies);
        w.colliders.clone_from(&t.colliders);
    }

    /// Advances the simulation by one `dt`.
    pub(crate) fn step(&mut self) {
        self.inner.step();
    }

    /// True when the two colliders have at least one active contact point.
    pub(crate) fn touching(&self, a: ColliderHandle, b: ColliderHandle) -> bool {
        self.inner
            .narrow_phase
            .contact_pair(a, b)
            .is_some_and(|p| p.has_any_active_contact())
    }

    /// A body by handle.
    pub(crate) fn body(&self, h: RigidBodyHandle) -> &RigidBody {
        &self.inner.bodies[h]
    }

    /// A body by handle, mutably.
    pub(crate) fn body_mut(&mut self, h: RigidBodyHandle) -> &mut RigidBody {
        &mut self.inner.bodies[h]
    }
}
