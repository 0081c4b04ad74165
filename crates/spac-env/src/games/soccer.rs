//! Placeholder for soccer (being written).
#![allow(missing_docs, dead_code, unused)]
use crate::{Game, GameSpec, Policy, Scene, StepInfo};
#[derive(Debug, Clone, Default)]
pub struct SoccerConfig {  }

pub struct Soccer { spec: GameSpec }
impl Soccer { pub fn new(_c: SoccerConfig) -> Self { Self { spec: crate::games::push::Push::new(Default::default()).spec().clone() } } }
impl Game for Soccer {
    fn spec(&self) -> &GameSpec { &self.spec }
    fn reset(&mut self, _seed: u64) {}
    fn advance(&mut self, _a: &[f32], _r: &mut [f32]) -> StepInfo { StepInfo::default() }
    fn observe(&self, _p: usize, _o: &mut [f32]) {}
    fn extra_state(&self, _s: usize, _o: &mut [f32]) {}
    fn mirror(&mut self) {}
    fn elapsed(&self) -> u32 { 0 }
    fn draw(&self, _s: &mut Scene) {}
}
#[derive(Debug, Clone, Default)]
pub struct Scripted;
impl Policy for Scripted { fn act(&mut self, _o: &[f32], _a: &mut [f32]) {} fn name(&self) -> &str { "x" } }
