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
//!   fitted on a sample of at most [`DICTIONARY_QUERIES`] of its queries
//!   ([`DictionarySample`], the same in any frame order), so the cost does
//!   not grow with the set.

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

/// An operator that needs a set, asked of one frame audited on its own
/// with no calibration set (the online auditor of a closed loop).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("removal `{}` needs the {} of a set of frames, which one frame on its own does not have", .0.audit_name(), if matches!(.0, RemovalOperator::Mean) { "mean query" } else { "prototype dictionary" })]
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

/// The seed of a real set's dictionary: the keys of [`DictionarySample`]
/// and its k-means (the bench seeds k-means with the scene set's seed). One
/// constant, so an audit's plans are the same on every run.
pub const DICTIONARY_SEED: u64 = 0;

/// The queries a real set's prototype dictionary is fitted on: at most
/// [`DICTIONARY_QUERIES`] of the rows offered, the same whatever order the
/// frames come in. Each row gets a key, a hash of its values seeded with
/// [`DICTIONARY_SEED`], and the rows of smallest key are kept (a bottom-k
/// sample: uniform over the rows, since the hash does not favour any), in
/// key order, so k-means sees the same input for the same files in any
/// order and with any number of workers.
#[derive(Debug, Clone)]
pub struct DictionarySample {
    dim: usize,
    capacity: usize,
    kept: std::collections::BinaryHeap<KeyedRow>,
    offered: usize,
}

/// A row and its key, ordered by the key and then the row's bits (two
/// different rows share a 64-bit key only by a collision; the tie-break
/// keeps even that independent of the order).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
struct KeyedRow {
    key: u64,
    bits: Vec<u64>,
}

impl DictionarySample {
    /// An empty sample of `dim`-wide rows, at most [`DICTIONARY_QUERIES`].
    pub fn new(dim: usize) -> Self {
        Self::with_capacity(dim, DICTIONARY_QUERIES)
    }

    /// An empty sample keeping at most `capacity` rows.
    pub fn with_capacity(dim: usize, capacity: usize) -> Self {
        Self { dim: dim.max(1), capacity, kept: std::collections::BinaryHeap::new(), offered: 0 }
    }

    /// Offers one frame's queries (row-major, `dim` wide).
    pub fn offer(&mut self, queries: &[f64]) {
        for row in queries.chunks_exact(self.dim) {
            self.offered += 1;
            let bits: Vec<u64> = row.iter().map(|v| v.to_bits()).collect();
            let keyed = KeyedRow { key: row_key(&bits), bits };
            if self.kept.len() < self.capacity {
                self.kept.push(keyed);
            } else if self.kept.peek().is_some_and(|largest| keyed < *largest) {
                self.kept.pop();
                self.kept.push(keyed);
            }
        }
    }

    /// Number of rows kept.
    pub fn len(&self) -> usize {
        self.kept.len()
    }

    /// Number of rows offered.
    pub fn offered(&self) -> usize {
        self.offered
    }

    pub fn is_empty(&self) -> bool {
        self.kept.is_empty()
    }

    /// The rows kept, in key order, row-major.
    pub fn into_rows(self) -> Vec<f64> {
        self.kept.into_sorted_vec().into_iter().flat_map(|k| k.bits.into_iter().map(f64::from_bits)).collect()
    }

    /// The dictionary: the mean and [`PROTOTYPES`] k-means prototypes of the
    /// rows kept.
    pub fn fit(self) -> Substitutes {
        let dim = self.dim;
        Substitutes::fit(&self.into_rows(), dim, PROTOTYPES, DICTIONARY_SEED)
    }
}

/// A row's key: splitmix64's finaliser folded over its bits, started from
/// [`DICTIONARY_SEED`].
fn row_key(bits: &[u64]) -> u64 {
    let mix = |mut z: u64| {
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    };
    bits.iter().fold(mix(DICTIONARY_SEED ^ 0x9e37_79b9_7f4a_7c15), |h, &b| mix(h ^ b).wrapping_add(0x9e37_79b9_7f4a_7c15))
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

    /// Appends the rows that plan the scene with `removed` suppressed. A set
    /// that removes nothing gets one full-scene row: a dropping row that
    /// drops nothing, which every operator would plan alike (for callers
    /// with no full-scene plan of their own at hand; those with one use
    /// [`Masking::push_removal`]).
    pub fn push(&self, batch: &mut RemovalBatch, registered: &Registered, removed: &[bool]) -> RowSpan {
        self.push_removal(batch, registered, removed).unwrap_or_else(|| {
            let start = batch.rows();
            batch.push_row(removed, Fill::Drop);
            RowSpan { start, len: 1 }
        })
    }

    /// Appends the rows that plan the scene with `removed` suppressed, or
    /// none (`None`) when `removed` is empty: the caller's full-scene plan
    /// stands for that set, so a call does not plan it again.
    pub fn push_removal(&self, batch: &mut RemovalBatch, registered: &Registered, removed: &[bool]) -> Option<RowSpan> {
        if !removed.iter().any(|&r| r) {
            return None;
        }
        let start = batch.rows();
        if registered.indices.is_empty() {
            batch.push_row(removed, Fill::Drop);
            return Some(RowSpan { start, len: 1 });
        }
        for &k in &registered.indices {
            batch.push_row(removed, Fill::Substitute(k));
        }
        Some(RowSpan { start, len: registered.indices.len() })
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
            "removal `mean` needs the mean query of a set of frames, which one frame on its own does not have"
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
        assert_eq!(m.push_removal(&mut batch, &reg, &[false, false]), None, "nothing removed, no row");
        assert_eq!(batch.rows(), 3);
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
    fn the_dictionary_sample_is_the_same_in_any_frame_order_and_bounded() {
        // Twelve frames of three 2-wide rows, all rows distinct.
        let frames: Vec<Vec<f64>> = (0..12).map(|f| (0..6).map(|k| f64::from(f * 6 + k) * 0.37 - 5.0).collect()).collect();
        let sample_of = |order: &[usize], capacity: usize| {
            let mut s = DictionarySample::with_capacity(2, capacity);
            for &f in order {
                s.offer(&frames[f]);
            }
            s.into_rows()
        };
        let forward: Vec<usize> = (0..12).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for capacity in [5, 36, 100] {
            let want = sample_of(&forward, capacity);
            assert_eq!(want.len(), 2 * capacity.min(36));
            for _ in 0..5 {
                let mut order = forward.clone();
                for i in (1..order.len()).rev() {
                    order.swap(i, rng.random_range(0..=i));
                }
                assert_eq!(sample_of(&order, capacity), want, "order {order:?}");
            }
        }
        // Whole rows of the frames, each at most once.
        let kept = sample_of(&forward, 5);
        let all: Vec<&[f64]> = frames.iter().flat_map(|f| f.chunks_exact(2)).collect();
        let rows: Vec<&[f64]> = kept.chunks_exact(2).collect();
        assert!(rows.iter().all(|r| all.contains(r)));
        assert!(rows.iter().enumerate().all(|(i, r)| !rows[..i].contains(r)));
        // A duplicate file adds copies of the same rows: still order-free.
        let twice = |first: bool| {
            let mut s = DictionarySample::with_capacity(2, 20);
            for f in if first { [0, 0, 1] } else { [1, 0, 0] } {
                s.offer(&frames[f]);
            }
            s.into_rows()
        };
        assert_eq!(twice(true), twice(false));
        // The default holds the budget; an empty sample fits the zero query.
        let mut big = DictionarySample::new(1);
        big.offer(&(0..10_000).map(f64::from).collect::<Vec<_>>());
        assert_eq!((big.len(), big.offered()), (DICTIONARY_QUERIES, 10_000));
        let none = DictionarySample::new(3);
        assert!(none.is_empty());
        assert_eq!(none.fit().prototypes, vec![vec![0.0; 3]]);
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
