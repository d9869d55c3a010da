//! The audited scene set the page works on, and everything derived from it.
//!
//! Two costs, kept apart:
//! - **Generate and audit** (ablation: one planner call per scene) happens
//!   only when the seed, seed count, scene count, planner or noise change.
//!   [`Generator`] steps the core's set audit (`bench::session::SetAudit`)
//!   of each seed in chunks, so the page can show progress and stay
//!   responsive, and gets exactly the bench's sets.
//! - **Re-threshold** (theta, rho_lo, rho_hi, lambda, criterion) keeps every
//!   frame's influence and rho and only re-scores PCR and the flag rule
//!   ([`Workspace::rescore`]); the removal operator only re-plans TCM.
//!
//! Everything here is pure (no browser API), so it is tested natively.

use cadet_core::bench::experiments::{BenchError, plan_reaches_agent, random_k_seed};
use cadet_core::bench::mock_planner::MockPlanner;
use cadet_core::bench::probe::masked_plan;
use cadet_core::bench::session::{AuditedSet, SetAudit};
use cadet_core::bench::spurgen::{AgentTruth, Environment, N_ENVIRONMENTS, Placement, Role, SpurGenConfig, SpurScene, generate};
use cadet_core::method::correction::{CorrectionCandidate, PlanCorrection, largest_correction};
use cadet_core::method::criteria::{Criterion, flags, invariance_rejected};
use cadet_core::method::influence::{AgentAudit, FrameAudit, relative_influence};
use cadet_core::method::pcr::pcr_terms;
use cadet_core::method::physics::PhysicsParams;
use cadet_core::method::tcm::{Masking, RemovalOperator, Substitutes};
use cadet_core::metrics::{FlagCounts, FlagScore, plan_distance};
use cadet_core::planner::PlanError;
use cadet_core::{AuditParams, ParamError};

use crate::state::settings::{EnvFilter, GenKey};

/// One seed's audited scenes.
#[derive(Debug, Clone)]
pub struct SeedSet {
    pub seed: u64,
    pub audited: AuditedSet,
    pub substitutes: Substitutes,
    /// Per class: invariance across environments rejected (invariance-only).
    pub rejected: Vec<bool>,
}

/// A scene's place in the workspace: (seed set, scene within it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SceneRef {
    pub set: usize,
    pub index: usize,
}

/// One line of the scene list.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneRow {
    /// Flat index (the URL's `scene`).
    pub flat: usize,
    pub seed: u64,
    pub id: usize,
    pub environment: Environment,
    pub agents: usize,
    pub flags: usize,
    /// Spurious by construction and not flagged.
    pub missed: usize,
    /// Flagged but not spurious by construction.
    pub false_flags: usize,
    /// Progress gained by TCM (`PlanCorrection::progress_gain_m`), metres.
    pub correction_m: f64,
    /// The TCM plan comes within 0.5 m of an in-corridor agent
    /// (`experiments::plan_reaches_agent`): a correction that is not safe.
    pub reaches_agent: bool,
}

impl SceneRow {
    pub fn errors(&self) -> usize {
        self.missed + self.false_flags
    }
}

/// Flag quality of one criterion over the whole workspace.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CriterionQuality {
    pub criterion: Criterion,
    pub flagged: usize,
    pub score: FlagScore,
}

/// The audited set and the current decision on it.
#[derive(Debug, Clone)]
pub struct Workspace {
    pub key: GenKey,
    pub planner: MockPlanner,
    pub sets: Vec<SeedSet>,
    pub refs: Vec<SceneRef>,
    pub params: AuditParams,
    pub criterion: Criterion,
    pub removal: RemovalOperator,
    /// The criterion's flags per flat scene.
    pub flags: Vec<Vec<bool>>,
    pub rows: Vec<SceneRow>,
    pub quality: Vec<CriterionQuality>,
    /// Per flat scene, the TCM outcome of its last mask under `removal`: a
    /// slider step changes few scenes' flags, so the rest are not re-planned.
    tcm: Vec<Option<TcmOutcome>>,
}

/// One scene's TCM plan measured against its base plan, for one mask.
#[derive(Debug, Clone, PartialEq)]
struct TcmOutcome {
    mask: Vec<bool>,
    correction_m: f64,
    reaches_agent: bool,
}

/// Generate-and-audit in chunks; `step` until it returns a workspace.
#[derive(Debug)]
pub struct Generator {
    key: GenKey,
    /// The first seed's set; each further seed's is `with_seed` of it.
    spurgen: SpurGenConfig,
    planner: MockPlanner,
    done: Vec<(u64, SetAudit)>,
    current: Option<(u64, SetAudit)>,
}

impl Generator {
    /// Errors: the key's noise is not a valid SpurGen noise level.
    pub fn new(key: GenKey) -> Result<Self, ParamError> {
        let spurgen = SpurGenConfig::new(key.scenes, key.seed, key.noise)?;
        Ok(Self { key, spurgen, planner: MockPlanner::new(key.planner), done: Vec::new(), current: None })
    }

    /// Fraction of scenes audited so far.
    pub fn progress(&self) -> f64 {
        let audited = self.done.iter().chain(&self.current).map(|(_, s)| s.progress().0).sum::<usize>();
        audited as f64 / (self.key.seeds * self.key.scenes).max(1) as f64
    }

    /// Audits up to `budget` scenes; `Ok(true)` once every seed is done.
    pub fn step(&mut self, budget: usize) -> Result<bool, PlanError> {
        let mut left = budget.max(1);
        while left > 0 && self.done.len() < self.key.seeds {
            let (seed, session) = self.current.get_or_insert_with(|| {
                let seed = self.key.seed.wrapping_add(self.done.len() as u64);
                let scenes = generate(&self.spurgen.with_seed(seed));
                (seed, SetAudit::new(self.planner, scenes, PhysicsParams::default(), self.key.stability, seed))
            });
            let before = session.progress().0;
            let finished = session.step(left)?;
            left -= (session.progress().0 - before).min(left);
            if finished {
                let seed = *seed;
                if let Some((_, session)) = self.current.take() {
                    self.done.push((seed, session));
                }
            }
        }
        Ok(self.done.len() == self.key.seeds)
    }

    /// The workspace, scored with `params`; `None` until `step` returned true.
    pub fn finish(self, params: AuditParams, criterion: Criterion, removal: RemovalOperator) -> Option<Workspace> {
        if self.done.len() != self.key.seeds {
            return None;
        }
        let planner = self.planner;
        let sets: Vec<SeedSet> = self
            .done
            .into_iter()
            .map(|(seed, session)| {
                let audited = session.finish(&params)?;
                let substitutes = audited.substitutes(&planner, seed);
                let rejected = invariance_rejected(&audited.frames, N_ENVIRONMENTS);
                Some(SeedSet { seed, audited, substitutes, rejected })
            })
            .collect::<Option<_>>()?;
        let refs =
            sets.iter().enumerate().flat_map(|(set, s)| (0..s.audited.scenes.len()).map(move |index| SceneRef { set, index })).collect();
        let mut ws = Workspace {
            key: self.key,
            planner,
            sets,
            refs,
            params,
            criterion,
            removal,
            flags: Vec::new(),
            rows: Vec::new(),
            quality: Vec::new(),
            tcm: Vec::new(),
        };
        ws.rescore(params, criterion, removal);
        Some(ws)
    }
}

impl Workspace {
    /// Generates and audits in one go (tests, the native speed example).
    pub fn build(key: GenKey, params: AuditParams, criterion: Criterion, removal: RemovalOperator) -> Result<Self, BenchError> {
        let mut g = Generator::new(key)?;
        while !g.step(usize::MAX)? {}
        g.finish(params, criterion, removal).ok_or_else(|| PlanError::Backend("generator stopped early".into()).into())
    }

    pub fn scene_count(&self) -> usize {
        self.refs.len()
    }

    pub fn scene(&self, flat: usize) -> Option<(&SeedSet, &SpurScene, &FrameAudit)> {
        let r = self.refs.get(flat)?;
        let set = self.sets.get(r.set)?;
        Some((set, set.audited.scenes.get(r.index)?, set.audited.frames.get(r.index)?))
    }

    /// Re-threshold without re-ablation: PCR scores and flags under new
    /// parameters, the criterion's flags, the scene list and flag quality.
    pub fn rescore(&mut self, params: AuditParams, criterion: Criterion, removal: RemovalOperator) {
        if removal != self.removal {
            self.tcm.clear();
        }
        self.params = params;
        self.criterion = criterion;
        self.removal = removal;
        for set in &mut self.sets {
            set.audited.rescore(&params);
        }
        let mut chosen = Vec::new();
        self.quality = Criterion::ALL
            .into_iter()
            .map(|c| {
                let flat: Vec<Vec<bool>> = self.sets.iter().flat_map(|s| criterion_flags(s, c, &params)).collect();
                let mut counts = FlagCounts::default();
                let mut flagged = 0;
                for (row, r) in flat.iter().zip(&self.refs) {
                    for (&flag, t) in row.iter().zip(&self.sets[r.set].audited.scenes[r.index].truth) {
                        counts.add(flag, t.role == Role::Spurious);
                        flagged += usize::from(flag);
                    }
                }
                if c == criterion {
                    chosen = flat;
                }
                CriterionQuality { criterion: c, flagged, score: counts.score() }
            })
            .collect();
        self.flags = chosen;
        self.rows = self.scene_rows();
    }

    /// The scene list; re-plans TCM only where a scene's mask changed.
    fn scene_rows(&mut self) -> Vec<SceneRow> {
        let mut cache = std::mem::take(&mut self.tcm);
        cache.resize(self.refs.len(), None);
        let rows = self
            .refs
            .iter()
            .zip(&mut cache)
            .enumerate()
            .map(|(flat, (r, cached))| {
                let set = &self.sets[r.set];
                let (scene, frame) = (&set.audited.scenes[r.index], &set.audited.frames[r.index]);
                let f = &self.flags[flat];
                let spurious = |t: &AgentTruth| t.role == Role::Spurious;
                let missed = f.iter().zip(&scene.truth).filter(|(fl, t)| !**fl && spurious(t)).count();
                let false_flags = f.iter().zip(&scene.truth).filter(|(fl, t)| **fl && !spurious(t)).count();
                let (correction_m, reaches_agent) = if f.iter().any(|&x| x) {
                    if cached.as_ref().is_none_or(|c| c.mask != *f) {
                        let (correction_m, reaches_agent) = self.tcm_plan(set, scene, f).map_or((0.0, false), |plan| {
                            (PlanCorrection::between(&frame.base_plan, &plan).progress_gain_m(), plan_reaches_agent(&plan, scene))
                        });
                        *cached = Some(TcmOutcome { mask: f.clone(), correction_m, reaches_agent });
                    }
                    cached.as_ref().map_or((0.0, false), |c| (c.correction_m, c.reaches_agent))
                } else {
                    (0.0, false)
                };
                SceneRow {
                    flat,
                    seed: set.seed,
                    id: scene.id,
                    environment: scene.environment,
                    agents: scene.perceived.len(),
                    flags: f.iter().filter(|&&x| x).count(),
                    missed,
                    false_flags,
                    correction_m,
                    reaches_agent,
                }
            })
            .collect();
        self.tcm = cache;
        rows
    }

    fn tcm_plan(&self, set: &SeedSet, scene: &SpurScene, mask: &[bool]) -> Result<Vec<[f64; 2]>, PlanError> {
        let masking = Masking { operator: self.removal, substitutes: &set.substitutes };
        masked_plan(&self.planner, scene, mask, &masking)
    }

    /// The scene view's data for one scene: plans and the functional
    /// sensitivity before and after TCM.
    pub fn detail(&self, flat: usize) -> Option<SceneDetail> {
        let (set, scene, frame) = self.scene(flat)?;
        let mask = self.flags.get(flat)?;
        let masking = Masking { operator: self.removal, substitutes: &set.substitutes };
        let tcm_plan = masked_plan(&self.planner, scene, mask, &masking).ok()?;
        let before: Vec<f64> = frame.agents.iter().map(|a| relative_influence(frame, a.influence_raw_m)).collect();
        let after = if mask.iter().any(|&m| m) {
            (0..mask.len())
                .map(|j| {
                    if mask[j] {
                        return Some(0.0);
                    }
                    let mut m = mask.clone();
                    m[j] = true;
                    masked_plan(&self.planner, scene, &m, &masking).ok().map(|p| plan_distance(&tcm_plan, &p))
                })
                .collect::<Option<Vec<f64>>>()?
        } else {
            before.clone()
        };
        Some(SceneDetail { base_plan: frame.base_plan.clone(), tcm_plan, before, after, flags: mask.clone() })
    }

    /// Scenes the environment filter admits, in flat order.
    pub fn visible(&self, env: EnvFilter) -> impl Iterator<Item = &SceneRow> {
        self.rows.iter().filter(move |r| env.admits(r.environment))
    }
}

/// `criterion`'s flags over one seed set (PCR flags must be scored).
pub fn criterion_flags(set: &SeedSet, criterion: Criterion, params: &AuditParams) -> Vec<Vec<bool>> {
    flags(criterion, &set.audited.frames, params, N_ENVIRONMENTS, random_k_seed(set.seed))
}

/// What the scene view draws beyond the scene itself.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneDetail {
    pub base_plan: Vec<[f64; 2]>,
    pub tcm_plan: Vec<[f64; 2]>,
    /// Relative plan change when the agent is ablated (before TCM).
    pub before: Vec<f64>,
    /// The same on top of the TCM mask; 0 for masked agents.
    pub after: Vec<f64>,
    pub flags: Vec<bool>,
}

/// How the scene list is ordered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SortKey {
    Scene,
    Correction,
    Flags,
    Errors,
}

impl SortKey {
    pub const ALL: [SortKey; 4] = [Self::Correction, Self::Flags, Self::Errors, Self::Scene];
    pub fn label(self) -> &'static str {
        match self {
            Self::Scene => "scene",
            Self::Correction => "TCM correction (m)",
            Self::Flags => "flags",
            Self::Errors => "errors (missed + false)",
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Self::Scene => "scene",
            Self::Correction => "correction",
            Self::Flags => "flags",
            Self::Errors => "errors",
        }
    }
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }
}

/// The scene the bench would show as its largest correction
/// (`method::correction::largest_correction`: the largest TCM gain among
/// scenes whose flags are all spurious by construction and whose TCM plan
/// reaches no in-corridor agent); when no scene qualifies, the page still
/// opens the largest gain.
pub fn most_corrected(ws: &Workspace) -> Option<&SceneRow> {
    let candidate = |r: &SceneRow, clean: bool| CorrectionCandidate { index: r.flat, progress_gain_m: r.correction_m, clean };
    let clean = largest_correction(ws.rows.iter().map(|r| candidate(r, r.flags > 0 && r.false_flags == 0 && !r.reaches_agent)));
    let pick = clean.or_else(|| largest_correction(ws.rows.iter().map(|r| candidate(r, true))))?;
    ws.rows.get(pick.index)
}

/// The rows in list order: largest first, ties by flat index.
pub fn sorted_rows<'a>(rows: impl Iterator<Item = &'a SceneRow>, key: SortKey) -> Vec<&'a SceneRow> {
    let mut v: Vec<&SceneRow> = rows.collect();
    match key {
        SortKey::Scene => {}
        SortKey::Correction => v.sort_by(|a, b| b.correction_m.total_cmp(&a.correction_m).then(a.flat.cmp(&b.flat))),
        SortKey::Flags => v.sort_by(|a, b| b.flags.cmp(&a.flags).then(a.flat.cmp(&b.flat))),
        SortKey::Errors => v.sort_by(|a, b| b.errors().cmp(&a.errors()).then(a.flat.cmp(&b.flat))),
    }
    v
}

/// One page of a list: which page it is, how many there are, and the
/// range of rows it holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ListPage {
    /// 0-based, clamped to the last page.
    pub page: usize,
    /// At least 1 (an empty list has one empty page).
    pub pages: usize,
    pub rows: std::ops::Range<usize>,
}

impl ListPage {
    /// The `page`-th page of `per_page` rows over a list of `total` rows; a
    /// page beyond the end (the list shrank) is the last one.
    pub fn of(total: usize, page: usize, per_page: usize) -> Self {
        let per_page = per_page.max(1);
        let pages = total.div_ceil(per_page).max(1);
        let page = page.min(pages - 1);
        let start = page * per_page;
        Self { page, pages, rows: start..(start + per_page).min(total) }
    }

    /// The page that holds row `position`.
    pub fn holding(position: usize, per_page: usize) -> usize {
        position / per_page.max(1)
    }
}

/// One agent's terms and decision, in words.
#[derive(Debug, Clone, PartialEq)]
pub struct Explanation {
    pub verdict: Verdict,
    pub lines: Vec<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Flagged,
    Protected,
    LeftAlone,
}

impl Verdict {
    pub fn label(self) -> &'static str {
        match self {
            Self::Flagged => "flagged",
            Self::Protected => "protected",
            Self::LeftAlone => "left alone",
        }
    }
}

/// Why `criterion` flagged, protected or left alone agent `a`.
pub fn explain(
    a: &AgentAudit,
    truth: &AgentTruth,
    flagged: bool,
    criterion: Criterion,
    params: &AuditParams,
    class_rejected: bool,
) -> Explanation {
    let (theta, rho_lo, rho_hi) = (params.theta(), params.rho_lo(), params.rho_hi());
    let rho = a.physics.rho;
    let terms = pcr_terms(params, a.influence, rho, a.sigma);
    let raw = terms.product;
    let mut lines = Vec::new();
    let verdict = if flagged {
        Verdict::Flagged
    } else if a.protected && criterion == Criterion::Pcr {
        Verdict::Protected
    } else {
        Verdict::LeftAlone
    };
    let floor_m = params.min_influence_m();
    if a.below_min_influence && matches!(criterion, Criterion::Pcr | Criterion::InfluenceOnly | Criterion::InvarianceOnly) {
        lines.push(format!(
            "Not scored: removing it moves the plan by {:.3} m, below the minimum raw influence {floor_m} m (I = {:.2} is only its share of this frame's largest effect).",
            a.influence_raw_m, a.influence
        ));
    }
    match criterion {
        Criterion::Pcr => {
            if a.protected {
                lines.push(format!(
                    "ρ = {rho:.3} ≥ ρ_hi = {rho_hi:.2}: physics says this agent can matter to the plan, so the hard gate protects it — PCR is forced to 0 whatever the planner does."
                ));
            } else {
                lines.push(format!(
                    "PCR = I·(1 − ρ)·(1 + λσ) = {:.3} × {:.3} × {:.3} = {raw:.3}{} ({} θ = {theta:.2}).",
                    terms.influence,
                    terms.implausibility,
                    terms.stability_boost,
                    if raw > 1.0 { ", clipped to 1" } else { "" },
                    if a.pcr > theta { ">" } else { "≤" }
                ));
                if flagged {
                    lines.push(format!(
                        "Flagged: the planner relies on it (I = {:.2}) although physics says it cannot matter (ρ = {rho:.2} < ρ_hi).",
                        a.influence
                    ));
                } else if a.influence <= theta {
                    lines.push(format!("Left alone: its influence is at most θ (I = {:.2} ≤ θ = {theta:.2}).", a.influence));
                } else {
                    lines.push(format!(
                        "Left alone: the planner reacts to it (I = {:.2}), but the physics prior (ρ = {rho:.2}) explains enough of that reaction.",
                        a.influence
                    ));
                }
            }
        }
        Criterion::InfluenceOnly => lines.push(format!(
            "Influence-only (occlusion) flags I > θ: I = {:.3} {} {theta:.2}; physics is not consulted.",
            a.influence,
            if a.influence > theta { ">" } else { "≤" }
        )),
        Criterion::PhysicsOnly => lines.push(format!(
            "Physics-only flags ρ < ρ_lo: ρ = {rho:.3} {} {rho_lo:.2}; the planner's reliance is not consulted.",
            if params.implausible(rho) { "<" } else { "≥" }
        )),
        Criterion::InvarianceOnly => lines.push(format!(
            "Invariance-only flags agents of classes whose raw influence differs across environments (ANOVA p < 0.05) with I > θ: {} is {}, I = {:.3}.",
            truth.category.name(),
            if class_rejected { "rejected" } else { "not rejected" },
            a.influence
        )),
        Criterion::RandomK => {
            lines.push("Random-k flags as many random agents per scene as PCR does: the decision says nothing about this agent.".into());
        }
        Criterion::ConfidenceK => {
            lines.push("Confidence-k flags PCR's count of the lowest-confidence agents per scene.".into());
        }
        Criterion::None => lines.push("No module: nothing is flagged.".into()),
    }
    let spurious = truth.role == Role::Spurious;
    lines.push(format!(
        "Ground truth: {} {} ({}) — {}.",
        role_name(truth.role),
        truth.category.name(),
        placement_name(truth),
        match (flagged, spurious) {
            (true, true) => "a correct flag",
            (true, false) => "a false flag",
            (false, true) => "a missed spurious object",
            (false, false) => "correctly left unflagged",
        }
    ));
    Explanation { verdict, lines }
}

pub fn role_name(r: Role) -> &'static str {
    match r {
        Role::Causal => "causal",
        Role::Benign => "benign",
        Role::Spurious => "spurious",
    }
}

fn placement_name(t: &AgentTruth) -> &'static str {
    match t.placement {
        Placement::InPath => "in path",
        Placement::CutIn => "cut-in",
        Placement::OffPath => "off path",
        Placement::LaneEdge => "at the lane edge",
        Placement::Inserted => "inserted",
    }
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    use cadet_core::bench::mock_planner::PlannerVariant;
    use cadet_core::bench::session::audit_set;
    use cadet_core::method::correction::progress_m;
    use cadet_core::method::stability::StabilityMode;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    fn key(scenes: usize, seeds: usize) -> GenKey {
        GenKey { seed: 3, seeds, scenes, planner: PlannerVariant::Default, noise: 0.0, stability: StabilityMode::Class }
    }

    #[test]
    fn pages_cover_the_list_once_and_clamp_at_the_end() {
        assert_eq!(ListPage::of(0, 0, 60), ListPage { page: 0, pages: 1, rows: 0..0 });
        assert_eq!(ListPage::of(60, 0, 60), ListPage { page: 0, pages: 1, rows: 0..60 });
        assert_eq!(ListPage::of(61, 1, 60), ListPage { page: 1, pages: 2, rows: 60..61 });
        assert_eq!(ListPage::of(400, 3, 60), ListPage { page: 3, pages: 7, rows: 180..240 });
        // A page beyond the end (the set shrank) is the last one.
        assert_eq!(ListPage::of(130, 9, 60), ListPage { page: 2, pages: 3, rows: 120..130 });
        // Every row is on exactly one page, the one `holding` names.
        let total = 257;
        let mut seen = vec![0; total];
        for page in 0..ListPage::of(total, 0, 60).pages {
            for row in ListPage::of(total, page, 60).rows {
                seen[row] += 1;
                assert_eq!(ListPage::holding(row, 60), page);
            }
        }
        assert!(seen.iter().all(|&n| n == 1));
    }

    #[test]
    fn chunked_generation_equals_audit_set() {
        let params = AuditParams::default();
        let mut g = Generator::new(key(45, 2)).unwrap();
        let mut steps = 0;
        while !g.step(7).unwrap() {
            steps += 1;
        }
        assert!(steps > 10);
        let ws = g.finish(params, Criterion::Pcr, RemovalOperator::Null).unwrap();
        for (k, set) in ws.sets.iter().enumerate() {
            let scenes = generate(&SpurGenConfig::clean(45, 3 + k as u64));
            let reference = audit_set(&ws.planner, scenes, &PhysicsParams::default(), &params, StabilityMode::Class, 3 + k as u64).unwrap();
            assert_eq!(set.audited.frames, reference.frames);
            assert_eq!(set.audited.scenes, reference.scenes);
        }
        assert_eq!(ws.scene_count(), 90);
    }

    #[test]
    fn rescoring_equals_a_fresh_audit_with_the_new_params() {
        let mut ws = Workspace::build(key(60, 1), AuditParams::default(), Criterion::Pcr, RemovalOperator::Null).unwrap();
        let p = AuditParams::new(0.3, 0.1, 0.8, 0.5).unwrap();
        ws.rescore(p, Criterion::Pcr, RemovalOperator::Mean);
        let fresh = Workspace::build(key(60, 1), p, Criterion::Pcr, RemovalOperator::Mean).unwrap();
        assert_eq!(ws.sets[0].audited.frames, fresh.sets[0].audited.frames);
        assert_eq!(ws.rows, fresh.rows);
        assert_eq!(ws.quality, fresh.quality);
    }

    #[test]
    fn kept_tcm_plans_equal_fresh_ones_across_steps_and_a_removal_change() {
        let mut ws = Workspace::build(key(60, 1), AuditParams::default(), Criterion::Pcr, RemovalOperator::Null).unwrap();
        for (theta, removal) in
            [(0.3, RemovalOperator::Null), (0.45, RemovalOperator::Null), (0.3, RemovalOperator::Mean), (0.5, RemovalOperator::Mean)]
        {
            let p = AuditParams::new(theta, 0.2, 0.6, 1.0).unwrap();
            ws.rescore(p, Criterion::Pcr, removal);
            let fresh = Workspace::build(key(60, 1), p, Criterion::Pcr, removal).unwrap();
            assert_eq!(ws.rows, fresh.rows, "theta {theta}, {removal:?}");
        }
    }

    #[test]
    fn lower_theta_flags_at_least_as_many_agents() {
        let mut ws = Workspace::build(key(60, 1), AuditParams::default(), Criterion::Pcr, RemovalOperator::Null).unwrap();
        let at = |ws: &Workspace| ws.flags.iter().flatten().filter(|&&f| f).count();
        let before = at(&ws);
        ws.rescore(AuditParams::new(0.2, 0.2, 0.6, 1.0).unwrap(), Criterion::Pcr, RemovalOperator::Null);
        assert!(at(&ws) >= before);
        let pcr = ws.quality.iter().find(|q| q.criterion == Criterion::Pcr).unwrap();
        assert_eq!(pcr.flagged, at(&ws));
    }

    #[test]
    fn detail_masks_flagged_agents_and_sorting_puts_largest_first() {
        let ws = Workspace::build(key(60, 1), AuditParams::default(), Criterion::Pcr, RemovalOperator::Null).unwrap();
        let rows = sorted_rows(ws.rows.iter(), SortKey::Correction);
        assert!(rows.windows(2).all(|w| w[0].correction_m >= w[1].correction_m));
        let top = rows[0];
        assert!(top.flags > 0 && top.correction_m > 0.0);
        let d = ws.detail(top.flat).unwrap();
        for (k, &f) in d.flags.iter().enumerate() {
            if f {
                assert_eq!(d.after[k], 0.0);
            }
        }
        assert!(progress_m(&d.tcm_plan) > progress_m(&d.base_plan));
        let best = most_corrected(&ws).unwrap();
        assert!(best.flags > 0 && best.false_flags == 0 && !best.reaches_agent, "{best:?}");
    }

    #[test]
    fn explanations_name_the_rule() {
        let ws = Workspace::build(key(60, 1), AuditParams::default(), Criterion::Pcr, RemovalOperator::Null).unwrap();
        let (set, scene, frame) = ws.scene(0).unwrap();
        let a = &frame.agents[0];
        let e = explain(a, &scene.truth[0], a.flagged, Criterion::Pcr, &ws.params, set.rejected[scene.truth[0].category.index()]);
        assert!(!e.lines.is_empty());
        if a.protected {
            assert_eq!(e.verdict, Verdict::Protected);
            assert!(e.lines[0].contains("ρ_hi"));
        }
    }
}
