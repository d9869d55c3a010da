//! The frames the audit's figures draw, chosen while the records stream: the
//! flagged frames whose plan TCM moved most, and those where PCR and
//! influence-only disagree most.

use cadet_core::method::correction::PlanCorrection;
use cadet_core::record::FrameRecord;

/// The few records the figures draw, kept while streaming.
#[derive(Debug, Default)]
pub struct FigureFrames {
    affected: Vec<(f64, FrameRecord)>,
    disagreeing: Vec<(f64, FrameRecord)>,
}

/// Frames each figure set draws, at most.
const PER_FIGURE: usize = 3;

impl FigureFrames {
    pub(super) fn offer(&mut self, record: &FrameRecord) {
        let change = PlanCorrection::between(&record.plan_base, &record.plan_tcm).final_displacement_m;
        let disagreement = record.agents.iter().filter(|a| a.flagged != a.flagged_influence_only).count() as f64;
        if record.agents.iter().any(|a| a.flagged) {
            keep_top(&mut self.affected, change, record);
        }
        if disagreement > 0.0 {
            keep_top(&mut self.disagreeing, disagreement, record);
        }
    }
    /// The flagged frames whose plan TCM moved most.
    pub(crate) fn affected(&self) -> Vec<FrameRecord> {
        self.affected.iter().map(|(_, r)| r.clone()).collect()
    }
    /// The frames where PCR and influence-only disagree most.
    pub(crate) fn disagreeing(&self) -> Vec<FrameRecord> {
        self.disagreeing.iter().map(|(_, r)| r.clone()).collect()
    }
}

fn keep_top(list: &mut Vec<(f64, FrameRecord)>, key: f64, record: &FrameRecord) {
    if list.len() < PER_FIGURE || list.last().is_some_and(|(k, _)| key > *k) {
        list.push((key, record.clone()));
        list.sort_by(|a, b| b.0.total_cmp(&a.0));
        list.truncate(PER_FIGURE);
    }
}
