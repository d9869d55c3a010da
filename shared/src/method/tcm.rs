//! Test-time causal masking (paper Eq. 13): suppress the flagged set and
//! re-plan, `a_dagger = f_without_F(Q, e)`, with one of four removal
//! operators:
//! - `null`: the flagged queries are dropped (key padding);
//! - `zero`: replaced by the zero query (a feature-zeroing ablation, which is
//!   not removal: biases and embeddings still act);
//! - `mean`: replaced by the mean query of the audited set;
//! - `prototype`: the backdoor-style variant, the plan averaged over a
//!   dictionary of context prototypes `{p_c}` substituted for the flagged
//!   queries, `a_dagger = 1/|C| sum_c f(Q | q_F <- p_c, e)`. The dictionary is
//!   k-means over the audited set's queries (k-means++ seeded, Lloyd
//!   iterations), so it is deterministic per seed. A set of real frames is
//!   fitted on an even share of each frame's queries
//!   ([`dictionary_share`], [`sample_rows`]): at most
//!   [`DICTIONARY_QUERIES`] rows, so the cost does not grow with the set.

use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::params::UnknownName;
use crate::planner::{Fill, PlanBatch, RemovalBatch};

/// How flagged (and ablated) agents are removed: the one list of removal
/// operators. Its names are two fixed contracts (DESIGN.md section 2): the
/// bench says `null` for dropping a query ([`RemovalOperator::name`]);
/// `cadet audit`, the server's `params` and its runs say `mask`, the key
/// padding that realises it on a real head ([`RemovalOperator::audit_name`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RemovalOperator {
    Null,
    Zero,
    Mean,
    Prototype,
}

/// A removal operator written and read by its audit name (`mask`, `zero`,
/// `mean`, `prototype`: `cadet audit --removal`, the server's `params.removal`,
/// summary.json's `removal`), for serde's `with`; either name reads.
pub mod by_audit_name {
    use serde::{Deserialize, Deserializer, Serializer};

    use super::RemovalOperator;

    #[allow(clippy::trivially_copy_pass_by_ref, reason = "serde's `with` hands the field by reference")]
    pub fn serialize<S: Serializer>(removal: &RemovalOperator, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(removal.audit_name())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<RemovalOperator, D::Error> {
        let name = String::deserialize(d)?;
        RemovalOperator::parse_audit(&name).map_err(serde::de::Error::custom)
    }
}

/// An operator that needs a whole set, asked of one frame audited on its
/// own (the online auditor of a closed loop).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("removal `{}` needs the {} of a whole set; one frame is audited with mask or zero", .0.audit_name(), if matches!(.0, RemovalOperator::Mean) { "mean query" } else { "prototype dictionary" })]
pub struct NotOneFrame(RemovalOperator);

impl RemovalOperator {
    /// Every operator: the bench and the audit of a set of real frames
    /// offer them all (the audit fits the mean and the dictionary between
    /// its two stages).
    pub const ALL: [RemovalOperator; 4] = [Self::Null, Self::Zero, Self::Mean, Self::Prototype];

    /// The bench's name (`cadet bench --removal`, `config.removal`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Null => "null",
            Self::Zero => "zero",
            Self::Mean => "mean",
            Self::Prototype => "prototype",
        }
    }

    /// The real-frame audit's name (`cadet audit --removal`, the server's
    /// `params.removal`): dropping a query is the head's key-padding mask.
    pub fn audit_name(self) -> &'static str {
        match self {
            Self::Null => "mask",
            other => other.name(),
        }
    }

    /// What the operator does, in a line (the CLI's help, the page's choices).
    pub fn description(self) -> &'static str {
        match self {
            Self::Null => "drop the agent: key-padding mask, it leaves attention (the removal operator)",
            Self::Zero => "replace the agent's query by zeros (an ablation, not removal: biases and embeddings still act)",
            Self::Mean => "replace the agent's query by the set's mean query",
            Self::Prototype => "average the plans over a k-means dictionary of context prototypes (backdoor-style)",
        }
    }

    /// By its bench name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|o| o.name() == name)
    }

    /// By either of its names (`mask` and `null` are the same operator).
    pub fn from_any_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|o| o.name() == name || o.audit_name() == name)
    }

    /// By its bench name, or why not (the bench's names listed); `mask`,
    /// the audit's name of `null`, reads too, as `cadet bench --removal` takes it.
    pub fn parse(name: &str) -> Result<Self, UnknownName> {
        Self::from_any_name(name).ok_or_else(|| UnknownName::new("removal", name, Self::ALL.map(Self::name)))
    }

    /// By either name, or why not, listing the audit's names.
    pub fn parse_audit(name: &str) -> Result<Self, UnknownName> {
        Self::from_any_name(name).ok_or_else(|| UnknownName::new("removal", name, Self::ALL.map(Self::audit_name)))
    }

    /// The operators of one frame audited on its own: no set, so no mean
    /// query and no dictionary.
    pub const ONE_FRAME: [RemovalOperator; 2] = [Self::Null, Self::Zero];

    /// Whether one frame audited on its own can remove this way.
    pub fn check_one_frame(self) -> Result<Self, NotOneFrame> {
        if Self::ONE_FRAME.contains(&self) { Ok(self) } else { Err(NotOneFrame(self)) }
    }
}

/// Size of the prototype dictionary of the backdoor-style TCM, for the
/// bench and real frames alike.
pub const PROTOTYPES: usize = 4;

/// How many queries a real set's dictionary is fitted on at most: k-means
/// over every agent of a long recording would cost memory and time in
/// proportion to it, and 4,096 rows (1,024 per prototype) already pin the
/// centres down.
pub const DICTIONARY_QUERIES: usize = 4096;

/// The seed of a real set's dictionary: its k-means runs on ChaCha8 stream
/// 0 of it, frame `p`'s draw of its share on stream `p + 1` (the bench
/// seeds k-means with the scene set's seed). One constant, so an audit's
/// plans are the same on every run.
pub const DICTIONARY_SEED: u64 = 0;

/// The share of [`DICTIONARY_QUERIES`] of the frame at `position` among
/// `frames`: `floor((p + 1) Q / n) - floor(p Q / n)`, so the shares differ by
/// at most one, are spread evenly over the set (when it has more than `Q`
/// frames, every `n / Q`-th frame gives one) and add up to `Q` exactly.
pub fn dictionary_share(position: usize, frames: usize) -> usize {
    let (p, n, q) = (position as u128, frames.max(1) as u128, DICTIONARY_QUERIES as u128);
    ((p + 1) * q / n - p * q / n) as usize
}

/// Appends to `out` up to `share` of the rows of `queries` (row-major,
/// `dim` wide) of the frame at `position` (its index among the input
/// files): every row when there are no more, else `share` rows drawn
/// without replacement on stream `position + 1` of [`DICTIONARY_SEED`],
/// kept in their order.
pub fn sample_rows(queries: &[f64], dim: usize, share: usize, position: u64, out: &mut Vec<f64>) {
    let rows: Vec<&[f64]> = queries.chunks_exact(dim.max(1)).collect();
    if rows.len() <= share {
        out.extend(rows.iter().flat_map(|r| r.iter()));
        return;
    }
    // A partial Fisher-Yates shuffle of the row indices picks `share`.
    let mut order: Vec<usize> = (0..rows.len()).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(DICTIONARY_SEED);
    rng.set_stream(position.wrapping_add(1));
    for i in 0..share {
        let j = rng.random_range(i..order.len());
        order.swap(i, j);
    }
    let mut chosen = order[..share].to_vec();
    chosen.sort_unstable();
    out.extend(chosen.iter().flat_map(|&i| rows[i].iter()));
}

/// The substitute queries the non-null operators need, fitted once per
/// audited set.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Substitutes {
    pub dim: usize,
    pub mean: Vec<f64>,
    pub prototypes: Vec<Vec<f64>>,
}

impl Substitutes {
    /// Fits the mean query and a `k`-prototype dictionary to `queries`
    /// (row-major, `dim` wide).
    pub fn fit(queries: &[f64], dim: usize, k: usize, seed: u64) -> Self {
        let n = queries.len().checked_div(dim).unwrap_or(0);
        let mut mean = vec![0.0; dim];
        for row in queries.chunks_exact(dim.max(1)).take(n) {
            for (m, v) in mean.iter_mut().zip(row) {
                *m += v;
            }
        }
        if n > 0 {
            for m in &mut mean {
                *m /= n as f64;
            }
        }
        let prototypes = if n == 0 { vec![mean.clone()] } else { kmeans(queries, dim, k.clamp(1, n), seed) };
        Self { dim, mean, prototypes }
    }
}

fn sq_dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

fn kmeans(queries: &[f64], dim: usize, k: usize, seed: u64) -> Vec<Vec<f64>> {
    let rows: Vec<&[f64]> = queries.chunks_exact(dim).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // k-means++ initialisation.
    let mut centres: Vec<Vec<f64>> = vec![rows[rng.random_range(0..rows.len())].to_vec()];
    let mut nearest: Vec<f64> = rows.iter().map(|r| sq_dist(r, &centres[0])).collect();
    while centres.len() < k {
        let total: f64 = nearest.iter().sum();
        let pick = if total > 0.0 {
            let mut target = rng.random::<f64>() * total;
            let mut chosen = rows.len() - 1;
            for (i, d) in nearest.iter().enumerate() {
                if target < *d {
                    chosen = i;
                    break;
                }
                target -= d;
            }
            chosen
        } else {
            rng.random_range(0..rows.len())
        };
        centres.push(rows[pick].to_vec());
        for (d, r) in nearest.iter_mut().zip(&rows) {
            *d = d.min(sq_dist(r, &centres[centres.len() - 1]));
        }
    }
    let mut assignment = vec![0usize; rows.len()];
    for _ in 0..25 {
        let mut changed = false;
        for (a, r) in assignment.iter_mut().zip(&rows) {
            let best = (0..k).min_by(|&i, &j| sq_dist(r, &centres[i]).total_cmp(&sq_dist(r, &centres[j]))).unwrap_or(0);
            changed |= *a != best;
            *a = best;
        }
        let mut sums = vec![vec![0.0; dim]; k];
        let mut counts = vec![0usize; k];
        for (a, r) in assignment.iter().zip(&rows) {
            counts[*a] += 1;
            for (s, v) in sums[*a].iter_mut().zip(r.iter()) {
                *s += v;
            }
        }
        for c in 0..k {
            if counts[c] > 0 {
                centres[c] = sums[c].iter().map(|s| s / counts[c] as f64).collect();
            }
        }
        if !changed {
            break;
        }
    }
    centres
}

/// The rows one masked plan occupies in a batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RowSpan {
    pub start: usize,
    pub len: usize,
}

/// Adds masked-plan rows to batches with a fixed operator.
#[derive(Debug, Clone)]
pub struct Masking<'a> {
    pub operator: RemovalOperator,
    pub substitutes: &'a Substitutes,
}

/// Substitute indices registered in one batch.
#[derive(Debug, Clone)]
pub struct Registered {
    indices: Vec<usize>,
}

impl Masking<'_> {
    /// Registers the operator's substitutes in `batch` (once per batch).
    pub fn register(&self, batch: &mut RemovalBatch) -> Registered {
        let indices = match self.operator {
            RemovalOperator::Null => Vec::new(),
            RemovalOperator::Zero => vec![batch.add_substitute(vec![0.0; self.substitutes.dim])],
            RemovalOperator::Mean => vec![batch.add_substitute(self.substitutes.mean.clone())],
            RemovalOperator::Prototype => self.substitutes.prototypes.iter().map(|p| batch.add_substitute(p.clone())).collect(),
        };
        Registered { indices }
    }

    /// Appends the rows that plan the scene with `removed` suppressed.
    pub fn push(&self, batch: &mut RemovalBatch, registered: &Registered, removed: &[bool]) -> RowSpan {
        let start = batch.rows();
        if registered.indices.is_empty() || !removed.iter().any(|&r| r) {
            // Nothing removed: every operator gives the full-scene plan, a
            // dropping row that drops nothing (a real head plans it in the
            // batched call, not in a substitution call of its own).
            batch.push_row(removed, Fill::Drop);
            return RowSpan { start, len: 1 };
        }
        for &k in &registered.indices {
            batch.push_row(removed, Fill::Substitute(k));
        }
        RowSpan { start, len: registered.indices.len() }
    }
}

/// The plan a span stands for: its single row, or the average over the
/// prototype rows.
pub fn merged_plan(plans: &PlanBatch, span: RowSpan) -> Vec<[f64; 2]> {
    let mut out = vec![[0.0, 0.0]; plans.horizon()];
    for row in span.start..span.start + span.len {
        for (o, p) in out.iter_mut().zip(plans.plan(row)) {
            o[0] += p[0];
            o[1] += p[1];
        }
    }
    let n = span.len.max(1) as f64;
    for o in &mut out {
        o[0] /= n;
        o[1] /= n;
    }
    out
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn operators_by_both_names() {
        for op in RemovalOperator::ALL {
            assert_eq!(RemovalOperator::from_name(op.name()), Some(op));
            assert_eq!(RemovalOperator::from_any_name(op.audit_name()), Some(op));
        }
        assert_eq!(RemovalOperator::from_any_name("mask"), Some(RemovalOperator::Null));
        assert_eq!(RemovalOperator::from_name("mask"), None, "the bench's contract says null");
        assert_eq!(RemovalOperator::Zero.check_one_frame(), Ok(RemovalOperator::Zero));
        assert_eq!(RemovalOperator::Null.check_one_frame(), Ok(RemovalOperator::Null));
        assert_eq!(
            RemovalOperator::Mean.check_one_frame().unwrap_err().to_string(),
            "removal `mean` needs the mean query of a whole set; one frame is audited with mask or zero"
        );
        assert!(RemovalOperator::Prototype.check_one_frame().unwrap_err().to_string().contains("prototype dictionary"));
    }

    #[test]
    fn an_unknown_operator_is_refused_with_the_names_of_its_interface() {
        assert_eq!(RemovalOperator::parse("mask"), Ok(RemovalOperator::Null), "as cadet bench --removal mask");
        let bench = RemovalOperator::parse("blur").unwrap_err();
        assert_eq!(bench.to_string(), "removal `blur` is not one of null, zero, mean, prototype");
        assert_eq!(bench.choice(), "removal");
        assert_eq!(
            RemovalOperator::parse_audit("blur").unwrap_err().to_string(),
            "removal `blur` is not one of mask, zero, mean, prototype"
        );
        // Read by either name.
        assert_eq!(RemovalOperator::parse_audit("null"), Ok(RemovalOperator::Null));
        assert_eq!(RemovalOperator::parse_audit("prototype"), Ok(RemovalOperator::Prototype));
        // A client's long value is cut to 40 characters.
        let long = "x".repeat(100);
        assert_eq!(
            RemovalOperator::parse(&long).unwrap_err().to_string(),
            format!("removal `{}` is not one of null, zero, mean, prototype", "x".repeat(40))
        );
    }

    #[test]
    fn mean_and_prototypes_of_two_clusters() {
        let q = [0.0, 0.0, 0.2, 0.0, 10.0, 10.0, 10.2, 10.0];
        let s = Substitutes::fit(&q, 2, 2, 1);
        assert!((s.mean[0] - 5.1).abs() < 1e-12 && (s.mean[1] - 5.0).abs() < 1e-12);
        let mut protos = s.prototypes.clone();
        protos.sort_by(|a, b| a[0].total_cmp(&b[0]));
        assert!((protos[0][0] - 0.1).abs() < 1e-12 && (protos[1][0] - 10.1).abs() < 1e-12);
    }

    #[test]
    fn prototype_masking_spans_one_row_per_prototype() {
        let s = Substitutes { dim: 1, mean: vec![0.0], prototypes: vec![vec![1.0], vec![2.0], vec![3.0]] };
        let m = Masking { operator: RemovalOperator::Prototype, substitutes: &s };
        let mut batch = RemovalBatch::new(2);
        let reg = m.register(&mut batch);
        assert_eq!(m.push(&mut batch, &reg, &[true, false]).len, 3);
        assert_eq!(m.push(&mut batch, &reg, &[false, false]).len, 1);
        assert_eq!(batch.rows(), 4);
        assert_eq!(batch.fill(3), Fill::Drop, "nothing removed: the full scene, substituting nothing");
        let plans = PlanBatch::new(1, vec![[1.0, 0.0], [2.0, 0.0], [6.0, 0.0], [9.0, 9.0]]).unwrap();
        assert_eq!(merged_plan(&plans, RowSpan { start: 0, len: 3 }), vec![[3.0, 0.0]]);
        // Both coordinates are averaged: a lateral plan too.
        let lateral = PlanBatch::new(1, vec![[1.0, 1.0], [3.0, -3.0], [5.0, 5.0]]).unwrap();
        assert_eq!(merged_plan(&lateral, RowSpan { start: 0, len: 3 }), vec![[3.0, 1.0]]);
    }

    #[test]
    fn a_frames_share_of_the_dictionary() {
        assert_eq!(dictionary_share(0, 1), 4096);
        assert_eq!(dictionary_share(0, 0), 4096, "no frames reads as one");
        // 300 frames: shares of 13 and 14, adding up to the budget exactly.
        let shares: Vec<usize> = (0..300).map(|p| dictionary_share(p, 300)).collect();
        assert!(shares.iter().all(|&s| s == 13 || s == 14), "{shares:?}");
        assert_eq!(shares.iter().sum::<usize>(), DICTIONARY_QUERIES);
        // More frames than the budget: every other frame of 8,192 gives one.
        let shares: Vec<usize> = (0..8192).map(|p| dictionary_share(p, 8192)).collect();
        assert_eq!(shares.iter().sum::<usize>(), DICTIONARY_QUERIES);
        assert!(shares.chunks_exact(2).all(|pair| pair.iter().sum::<usize>() == 1), "spread evenly");
        // No overflow at the largest counts: of usize::MAX frames the last gives one.
        assert_eq!(dictionary_share(usize::MAX - 1, usize::MAX), 1);
        assert_eq!(dictionary_share(0, usize::MAX), 0);
    }

    #[test]
    fn a_frames_sample_is_whole_rows_in_order_and_the_same_for_its_position() {
        let q: Vec<f64> = (0..10).map(f64::from).collect(); // five rows of two
        let mut all = Vec::new();
        sample_rows(&q, 2, 5, 7, &mut all);
        assert_eq!(all, q, "every row when the frame has no more than its share");
        let mut some = Vec::new();
        sample_rows(&q, 2, 3, 7, &mut some);
        assert_eq!(some.len(), 6);
        let firsts: Vec<f64> = some.chunks_exact(2).map(|r| r[0]).collect();
        assert!(firsts.windows(2).all(|w| w[0] < w[1]), "distinct rows in order: {firsts:?}");
        assert!(some.chunks_exact(2).all(|r| r[1] == r[0] + 1.0), "whole rows");
        let mut again = Vec::new();
        sample_rows(&q, 2, 3, 7, &mut again);
        assert_eq!(some, again);
        // Another position draws on another stream: over 20 positions the
        // choice of 3 rows of 5 is not always the same.
        let draws: Vec<Vec<f64>> = (0..20)
            .map(|p| {
                let mut out = Vec::new();
                sample_rows(&q, 2, 3, p, &mut out);
                out
            })
            .collect();
        assert!(draws.iter().any(|d| *d != draws[0]));
        // Appends: a second frame's rows follow the first's.
        sample_rows(&q, 2, 1, 8, &mut again);
        assert_eq!(again.len(), 8);
    }

    #[test]
    fn substitutes_of_no_queries_are_the_zero_query() {
        // No audited agent: the mean and the one prototype are zeros, not 0 / 0.
        let s = Substitutes::fit(&[], 3, 4, 0);
        assert_eq!((s.mean.clone(), s.prototypes.clone()), (vec![0.0; 3], vec![vec![0.0; 3]]));
        // Identical queries with k = 2: the second centre draws no member and
        // keeps its place instead of becoming 0 / 0.
        let same = Substitutes::fit(&[1.0, 1.0, 1.0, 1.0], 1, 2, 0);
        assert_eq!(same.prototypes, vec![vec![1.0], vec![1.0]]);
    }
}
