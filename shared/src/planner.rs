//! The one interface the audit needs from a planner: plan a scene under a
//! batch of removal masks, in one call.
//!
//! Row `r` of a [`RemovalBatch`] says which agents are removed
//! (`removed[r * n + i]`) and how (`fills[r]`): dropped from the scene
//! (key-padding masked), or replaced by one of the batch's substitute queries
//! (the zero query, the mean query, or a context prototype). A planner that
//! runs a neural head turns the whole batch into one forward pass; the mock
//! planners share their per-agent work across rows.

use thiserror::Error;

/// How the removed agents of a row are removed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fill {
    /// The agent is dropped (masked out of attention).
    Drop,
    /// The agent's query is replaced by `substitutes[k]`.
    Substitute(usize),
}

/// A batch of removal rows over one scene with `n_agents` agents.
#[derive(Debug, Clone, PartialEq)]
pub struct RemovalBatch {
    n_agents: usize,
    removed: Vec<bool>,
    fills: Vec<Fill>,
    substitutes: Vec<Vec<f64>>,
}

impl RemovalBatch {
    pub fn new(n_agents: usize) -> Self {
        Self { n_agents, removed: Vec::new(), fills: Vec::new(), substitutes: Vec::new() }
    }

    /// A batch with the full scene in row 0 and one row per ablated agent.
    pub fn ablation(n_agents: usize) -> Self {
        Self::ablation_of(&vec![true; n_agents])
    }

    /// As [`RemovalBatch::ablation`], with rows only for the agents marked
    /// `ablated` (in index order).
    pub fn ablation_of(ablated: &[bool]) -> Self {
        let n_agents = ablated.len();
        let mut batch = Self::new(n_agents);
        batch.push_row(&vec![false; n_agents], Fill::Drop);
        for i in (0..n_agents).filter(|&i| ablated[i]) {
            batch.push_with(Fill::Drop, |j| j == i);
        }
        batch
    }

    /// Registers a substitute query and returns its index for [`Fill::Substitute`].
    pub fn add_substitute(&mut self, query: Vec<f64>) -> usize {
        self.substitutes.push(query);
        self.substitutes.len() - 1
    }

    /// Appends a row; `removed` must have one entry per agent.
    pub fn push_row(&mut self, removed: &[bool], fill: Fill) {
        assert_eq!(removed.len(), self.n_agents, "removal row length must equal the agent count");
        self.removed.extend_from_slice(removed);
        self.fills.push(fill);
    }

    /// Appends a row whose removed set is given by a predicate on the index.
    pub fn push_with(&mut self, fill: Fill, removed: impl Fn(usize) -> bool) {
        self.removed.extend((0..self.n_agents).map(removed));
        self.fills.push(fill);
    }

    pub fn n_agents(&self) -> usize {
        self.n_agents
    }

    pub fn rows(&self) -> usize {
        self.fills.len()
    }

    pub fn removed(&self, row: usize) -> &[bool] {
        &self.removed[row * self.n_agents..(row + 1) * self.n_agents]
    }

    /// Every row's removed set, row after row (`rows x n_agents`): the mask
    /// of a batched call, as it is.
    pub fn removed_rows(&self) -> &[bool] {
        &self.removed
    }

    pub fn fill(&self, row: usize) -> Fill {
        self.fills[row]
    }

    pub fn substitute(&self, index: usize) -> Option<&[f64]> {
        self.substitutes.get(index).map(Vec::as_slice)
    }

    /// What row `row` removes, in words: `the full scene`, `agent 3
    /// removed`, `agents 1, 4 removed`; a row past the batch says so.
    pub fn describe_row(&self, row: usize) -> String {
        if row >= self.rows() {
            return format!("past the batch's {} rows", self.rows());
        }
        let removed: Vec<String> = (0..self.n_agents).filter(|&j| self.removed(row)[j]).map(|j| j.to_string()).collect();
        match removed.as_slice() {
            [] => "the full scene".to_string(),
            [one] => format!("agent {one} removed"),
            many => format!("agents {} removed", many.join(", ")),
        }
    }
}

/// Plans for every row of a batch: `rows x horizon` waypoints, cumulative, in
/// metres in the ego frame.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanBatch {
    horizon: usize,
    points: Vec<[f64; 2]>,
}

impl PlanBatch {
    pub fn new(horizon: usize, points: Vec<[f64; 2]>) -> Result<Self, PlanError> {
        if horizon == 0 || !points.len().is_multiple_of(horizon) {
            return Err(PlanError::Shape { horizon, points: points.len() });
        }
        if let Some(at) = points.iter().position(|p| !(p[0].is_finite() && p[1].is_finite())) {
            return Err(PlanError::NonFinite { row: at / horizon.max(1), waypoint: at % horizon.max(1), row_removes: None });
        }
        Ok(Self { horizon, points })
    }

    pub fn horizon(&self) -> usize {
        self.horizon
    }

    pub fn rows(&self) -> usize {
        self.points.len() / self.horizon
    }

    pub fn plan(&self, row: usize) -> &[[f64; 2]] {
        &self.points[row * self.horizon..(row + 1) * self.horizon]
    }
}

#[derive(Debug, Error, PartialEq)]
pub enum PlanError {
    #[error("planner returned {points} waypoints, not a multiple of the horizon {horizon}")]
    Shape { horizon: usize, points: usize },
    /// `row_removes`, what the row removed, when the batch is known
    /// ([`plan_rows`]): a head that fails only without some agent is told
    /// apart from one that fails on every scene.
    #[error("planner returned a non-finite waypoint: waypoint {waypoint} of batch row {row}{}", row_removes.as_ref().map_or(String::new(), |what| format!(" ({what})")))]
    NonFinite { row: usize, waypoint: usize, row_removes: Option<String> },
    #[error("the batch has {expected} rows but the planner returned plans for {got}")]
    RowCount { expected: usize, got: usize },
    #[error("substitute query {index} is missing from the batch")]
    MissingSubstitute { index: usize },
    #[error("the planner's plans changed length between the calls for one frame: {first} waypoints, then {then}")]
    HorizonChanged { first: usize, then: usize },
    #[error("planner failed: {0}")]
    Backend(String),
}

/// `plans` against the frame's first plan: every call for one frame must
/// answer plans of one length, or they are compared waypoint by waypoint
/// with another horizon's.
pub fn same_horizon(plans: &PlanBatch, first: &[[f64; 2]]) -> Result<(), PlanError> {
    if plans.horizon() == first.len() { Ok(()) } else { Err(PlanError::HorizonChanged { first: first.len(), then: plans.horizon() }) }
}

/// Plans `batch` and checks that the planner answered one plan per row.
pub fn plan_rows<P: Planner>(planner: &P, scene: &P::Scene, batch: &RemovalBatch) -> Result<PlanBatch, PlanError> {
    let plans = planner.plan_batch(scene, batch).map_err(|e| match e {
        PlanError::NonFinite { row, waypoint, row_removes: None } => {
            PlanError::NonFinite { row, waypoint, row_removes: Some(batch.describe_row(row)) }
        }
        other => other,
    })?;
    if plans.rows() != batch.rows() {
        return Err(PlanError::RowCount { expected: batch.rows(), got: plans.rows() });
    }
    Ok(plans)
}

/// A frozen planner, seen only through forward passes.
pub trait Planner {
    type Scene;

    /// Number of waypoints per plan.
    fn horizon(&self) -> usize;

    /// Length of one agent query vector as the planner encodes it.
    fn query_dim(&self) -> usize;

    /// Appends the scene's agent queries (row-major, `n_agents x query_dim`)
    /// to `out`: the space in which mean and prototype removal substitute.
    fn queries(&self, scene: &Self::Scene, out: &mut Vec<f64>);

    /// Plans the scene once per row of `batch`.
    fn plan_batch(&self, scene: &Self::Scene, batch: &RemovalBatch) -> Result<PlanBatch, PlanError>;
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    /// Plans straight ahead, NaN in the rows that remove agent `nan_without`.
    struct NanWithout(usize);

    impl Planner for NanWithout {
        type Scene = ();
        fn horizon(&self) -> usize {
            2
        }
        fn query_dim(&self) -> usize {
            1
        }
        fn queries(&self, (): &(), _out: &mut Vec<f64>) {}
        fn plan_batch(&self, (): &(), batch: &RemovalBatch) -> Result<PlanBatch, PlanError> {
            let points = (0..batch.rows())
                .flat_map(|r| {
                    let y = if batch.removed(r)[self.0] { f64::NAN } else { 0.0 };
                    [[1.0, 0.0], [2.0, y]]
                })
                .collect();
            PlanBatch::new(2, points)
        }
    }

    #[test]
    fn a_non_finite_plan_names_its_row_and_what_the_row_removed() {
        assert_eq!(
            PlanBatch::new(2, vec![[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [f64::INFINITY, 0.0]]).unwrap_err(),
            PlanError::NonFinite { row: 1, waypoint: 1, row_removes: None }
        );
        let err = plan_rows(&NanWithout(2), &(), &RemovalBatch::ablation(4)).unwrap_err();
        assert_eq!(err.to_string(), "planner returned a non-finite waypoint: waypoint 1 of batch row 3 (agent 2 removed)");
        let mut batch = RemovalBatch::new(3);
        batch.push_row(&[false, false, false], Fill::Drop);
        batch.push_row(&[true, false, true], Fill::Drop);
        assert_eq!(
            (batch.describe_row(0), batch.describe_row(1), batch.describe_row(2)),
            ("the full scene".to_string(), "agents 0, 2 removed".to_string(), "past the batch's 2 rows".to_string())
        );
    }
}
