//! The online audit: one frame at a time, as a closed loop runs it every
//! tick, with what the batch audit estimates over its set given up front:
//! sigma per class, and for `mean` and `prototype` removal the substitutes
//! fitted on a calibration set of frames. With the batch's own set as the
//! calibration and the batch's sigma, a frame's record is the batch's.

use std::collections::HashMap;
use std::path::PathBuf;

use cadet_api::RunParams;
use cadet_core::method::pcr::score_frame;
use cadet_core::method::pipeline::{FrameInfo, internal_effect, stage_one, stage_two};
use cadet_core::method::stability::{Stability, StabilityMode};
use cadet_core::method::tcm::{DictionarySample, Masking, NotOneFrame, RemovalOperator, Substitutes};
use cadet_core::planner::Planner;
use cadet_core::record::{DictionaryInfo, FrameRecord};

use super::{Copies, FramesError, mean_query, query_sum, read_checked};
use crate::engine::OnnxPlanner;
use crate::frames::source::FrameSource;
use crate::frames::{Frame, FrameLimits, list_frames};

/// Why an online audit cannot be set up.
#[derive(Debug, thiserror::Error)]
pub enum OnlineError {
    /// `mean` or `prototype` removal without a calibration set.
    #[error("{0}")]
    NeedsCalibration(NotOneFrame),
    /// A calibration set given to an operator that reads none: it would
    /// be ignored without a word.
    #[error("removal `{}` substitutes nothing a set gives and reads no calibration frames; they are for mean and prototype removal", .0.audit_name())]
    CalibrationUnused(RemovalOperator),
    #[error("sigma of class `{class}` is {sigma}; sigma lies in [0, 1]")]
    Sigma { class: String, sigma: f64 },
    /// The calibration frames: none found, or some unusable (each named).
    #[error(transparent)]
    Calibration(FramesError),
}

/// What `mean` and `prototype` removal substitute, fitted on a calibration
/// set as the batch audit fits them on its own: the mean over every agent
/// query of the set (frame sums added exactly: in any order), and k-means over
/// a [`DictionarySample`] of them.
#[derive(Debug, Clone)]
pub struct Calibration {
    /// The mean, and the prototypes (the mean alone for mean removal).
    substitutes: Substitutes,
    /// Frames it was fitted on.
    pub frames: usize,
    /// Agent queries in them.
    pub queries: usize,
    /// What the dictionary was fitted on (`prototype` removal only).
    pub dictionary: Option<DictionaryInfo>,
}

impl Calibration {
    /// Fits `operator`'s substitutes on the frame files of `paths` (files,
    /// or folders of `*.safetensors`, listed as the batch audit lists them).
    /// Every frame must fit the head, and none may be a copy of another: a
    /// calibration that silently left frames out (or weighed one twice)
    /// would not be the set the user named. The error lists each unusable
    /// frame with its reason.
    pub fn fit(planner: &OnnxPlanner, paths: &[PathBuf], limits: &FrameLimits, operator: RemovalOperator) -> Result<Self, FramesError> {
        let files = list_frames(paths).map_err(FramesError::Listing)?;
        if files.is_empty() {
            return Err(FramesError::none_found(paths));
        }
        let dim = planner.query_dim().max(1);
        let mut sums = Vec::with_capacity(files.len());
        let mut sample = (operator == RemovalOperator::Prototype).then(|| DictionarySample::new(dim));
        let mut problems = Vec::new();
        let mut queries = Vec::new();
        let sources: Vec<FrameSource> = files.into_iter().map(FrameSource::at).collect();
        let mut copies = Copies::default();
        for (index, source) in sources.iter().enumerate() {
            match read_checked(planner, source, limits) {
                Ok(frame) => {
                    if let Some(reason) = copies.check(&sources, index, frame.contents, limits) {
                        problems.push(format!("{}: {reason}", source.name.display()));
                        continue;
                    }
                    queries.clear();
                    planner.queries(&frame, &mut queries);
                    sums.push((query_sum(&queries, dim), frame.agents.len()));
                    if let Some(sample) = &mut sample {
                        sample.offer(&queries);
                    }
                }
                Err(e) => problems.push(format!("{}: {e}", source.name.display())),
            }
        }
        if !problems.is_empty() {
            return Err(FramesError::Calibration { reasons: problems });
        }
        let mut substitutes = mean_query(sums.iter().map(|(sum, agents)| (sum.as_slice(), *agents)), dim);
        let dictionary = sample.map(|sample| {
            let (queries, queries_offered) = (sample.len(), sample.offered());
            substitutes.prototypes = sample.fit().prototypes;
            DictionaryInfo { prototypes: substitutes.prototypes.len(), queries, queries_offered }
        });
        let queries = sums.iter().map(|(_, agents)| agents).sum();
        Ok(Self { substitutes, frames: sums.len(), queries, dictionary })
    }
}

/// One frame at a time with sigma given per class: what a closed loop runs
/// every tick. Checked at construction, so a loop fails before its first
/// tick, not in it.
#[derive(Debug)]
pub struct OnlineAudit {
    planner: OnnxPlanner,
    run: RunParams,
    sigma_by_class: HashMap<String, f64>,
    /// The substitutes: fitted for `mean` and `prototype`, empty otherwise.
    substitutes: Substitutes,
    calibration: Option<Calibration>,
}

impl OnlineAudit {
    /// `calibration`: the frames `mean` and `prototype` removal fit their
    /// substitutes on (required for them; refused for `mask` and `zero`,
    /// which substitute nothing a set gives).
    pub fn new(
        planner: OnnxPlanner,
        run: RunParams,
        sigma_by_class: HashMap<String, f64>,
        calibration: Option<&[PathBuf]>,
    ) -> Result<Self, OnlineError> {
        if let Some((class, &sigma)) = sigma_by_class.iter().find(|(_, s)| !(s.is_finite() && (0.0..=1.0).contains(*s))) {
            return Err(OnlineError::Sigma { class: class.clone(), sigma });
        }
        let calibration = match (run.removal().check_one_frame(), calibration) {
            (Ok(_), None) => None,
            (Ok(operator), Some(_)) => return Err(OnlineError::CalibrationUnused(operator)),
            (Err(needs), None) => return Err(OnlineError::NeedsCalibration(needs)),
            (Err(_), Some(paths)) => {
                Some(Calibration::fit(&planner, paths, &FrameLimits::default(), run.removal()).map_err(OnlineError::Calibration)?)
            }
        };
        let substitutes = calibration.as_ref().map_or_else(
            || Substitutes { dim: planner.query_dim(), mean: vec![0.0; planner.query_dim()], prototypes: Vec::new() },
            |c| c.substitutes.clone(),
        );
        Ok(Self { planner, run, sigma_by_class, substitutes, calibration })
    }

    /// What `mean` or `prototype` removal was fitted on; `None` for `mask`
    /// and `zero`.
    pub fn calibration(&self) -> Option<&Calibration> {
        self.calibration.as_ref()
    }

    /// The frame's record. Stage 1, the scores, stage 2 and the internal
    /// effect are those of the batch audit of a set whose sigma (and, for
    /// `mean` and `prototype`, whose substitutes) are the ones given; a
    /// class without a sigma scores with sigma 0.
    pub fn audit(&self, frame: &Frame) -> Result<FrameRecord, String> {
        let (planner, run) = (&self.planner, &self.run);
        planner.check_frame(frame)?;
        let masking = Masking { operator: run.removal(), substitutes: &self.substitutes };
        // Where the batch audit plans the base CSI-rho deletion: in stage 1
        // for the operators one frame can remove with, in stage 2 for those
        // whose substitutes come from the set (the batch knows them only
        // after stage 1), so the two give the same bits.
        let first_masking = run.removal().check_one_frame().is_ok().then_some(&masking);
        let mut first =
            stage_one(planner, frame, &run.physics(), &run.params(), run.min_score(), first_masking).map_err(|e| e.to_string())?;
        let sigma: Vec<f64> =
            (0..frame.agents.len()).map(|i| self.sigma_by_class.get(frame.class_name(i)).copied().unwrap_or(0.0)).collect();
        let stability = match run.stability() {
            StabilityMode::Class => Stability::PerAgent { sigma: vec![sigma] },
            StabilityMode::None | StabilityMode::Rerender => Stability::none(0),
        };
        score_frame(&mut first.audit, 0, &run.params(), &stability);
        let mut record = stage_two(planner, frame, &first, &run.params(), &masking).map_err(|e| e.to_string())?;
        if run.internal() {
            internal_effect(planner, frame, &first, &mut record, &masking).map_err(|e| e.to_string())?;
        }
        Ok(record)
    }
}
