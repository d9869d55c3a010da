//! The controls: every setting of the page, each a labelled native input
//! (keyboard-operable as is: Tab to it, arrows or typing to change it).
//! Number fields apply on change (Enter or leaving the field); sliders apply
//! while they move. Each control reads its own value through a memo, so a
//! slider step writes one input's value, not every control's.

use cadet_core::AuditParams;
use cadet_core::bench::mock_planner::PlannerVariant;
use cadet_core::method::criteria::Criterion;
use cadet_core::method::stability::StabilityMode;
use cadet_core::method::tcm::RemovalOperator;
use leptos::prelude::*;

use crate::state::settings::{EnvFilter, MAX_NOISE, MAX_SCENES, MAX_SEEDS, Notice, Settings};
use crate::state::workbench::AppState;

/// Human label of a criterion.
pub fn criterion_label(c: Criterion) -> &'static str {
    match c {
        Criterion::Pcr => "PCR (physics-grounded)",
        Criterion::InfluenceOnly => "influence-only (occlusion)",
        Criterion::PhysicsOnly => "physics-only (ρ < ρ_lo)",
        Criterion::InvarianceOnly => "invariance-only (ANOVA)",
        Criterion::RandomK => "random-k (count-matched)",
        Criterion::ConfidenceK => "confidence-k (count-matched)",
        Criterion::None => "none (no module)",
    }
}

/// A whole-number field; a value out of range is refused with a notice.
#[component]
fn IntField(
    state: AppState,
    id: &'static str,
    label: &'static str,
    min: u64,
    max: u64,
    get: fn(&Settings) -> u64,
    set: fn(&mut Settings, u64),
) -> impl IntoView {
    let value = Memo::new(move |_| get(&state.settings.get()));
    view! {
        <div class="field">
            <label for=id>{label}</label>
            <input
                id=id
                type="number"
                min=min
                max=max
                step="1"
                prop:value=move || value.get().to_string()
                on:change=move |ev| {
                    let raw = event_target_value(&ev);
                    match raw.trim().parse::<u64>() {
                        Ok(v) if (min..=max).contains(&v) => state.change(|s| set(s, v)),
                        _ => {
                            state.notices.update(|n| n.push(Notice(format!("{label}: {raw:?} is not a whole number from {min} to {max}; kept the previous value"))));
                            // Show the kept value again (the memo would not notify: it did not change).
                            event_target::<web_sys::HtmlInputElement>(&ev).set_value(&value.get_untracked().to_string());
                        }
                    }
                }
            />
        </div>
    }
}

/// A slider's value as shown beside it: two decimals, or every digit of a
/// value between the steps (one a link set, `?theta=0.537`), which the
/// run uses and two decimals would misstate.
fn shown(value: f64) -> String {
    let two = format!("{value:.2}");
    if two.parse::<f64>() == Ok(value) { two } else { value.to_string() }
}

/// A slider with its value shown beside it.
#[component]
fn Slider(
    state: AppState,
    id: &'static str,
    label: &'static str,
    hint: &'static str,
    min: f64,
    max: f64,
    step: f64,
    get: fn(&Settings) -> f64,
    set: fn(&mut Settings, f64),
) -> impl IntoView {
    let value = Memo::new(move |_| get(&state.settings.get()));
    view! {
        <div class="field slider">
            <label for=id>
                <span class="name" id=format!("{id}-name")>{label}</span>
                <output for=id id=format!("{id}-value") aria-live="off">{move || shown(value.get())}</output>
            </label>
            // Named by the label's text alone (not the value shown beside it: a
            // screen reader reads the slider's value itself).
            <input
                id=id
                type="range"
                min=min
                max=max
                step=step
                aria-labelledby=format!("{id}-name")
                aria-describedby=format!("{id}-hint")
                prop:value=move || value.get().to_string()
                on:input=move |ev| {
                    if let Ok(v) = event_target_value(&ev).parse::<f64>() {
                        state.change(|s| set(s, v));
                    }
                }
            />
            <small id=format!("{id}-hint") class="hint">{hint}</small>
        </div>
    }
}

/// A select over named options.
#[component]
fn Choice(
    state: AppState,
    id: &'static str,
    label: &'static str,
    options: Vec<(&'static str, &'static str)>,
    get: fn(&Settings) -> &'static str,
    set: fn(&mut Settings, &str),
) -> impl IntoView {
    let current = Memo::new(move |_| get(&state.settings.get()));
    view! {
        <div class="field">
            <label for=id>{label}</label>
            <select
                id=id
                prop:value=move || current.get()
                on:change=move |ev| {
                    let v = event_target_value(&ev);
                    state.change(|s| set(s, &v));
                }
            >
                {options
                    .into_iter()
                    .map(|(value, text)| {
                        view! {
                            <option value=value selected=move || current.get() == value>
                                {text}
                            </option>
                        }
                    })
                    .collect_view()}
            </select>
        </div>
    }
}

/// Sets one PCR parameter, keeping rho_lo <= rho_hi by moving the other bound.
fn set_param(s: &mut Settings, name: &str, v: f64) {
    let p = s.params;
    let (mut theta, mut lo, mut hi, mut lambda) = (p.theta(), p.rho_lo(), p.rho_hi(), p.lambda());
    match name {
        "theta" => theta = v,
        "rho_lo" => {
            lo = v;
            hi = hi.max(v);
        }
        "rho_hi" => {
            hi = v;
            lo = lo.min(v);
        }
        _ => lambda = v,
    }
    if let Ok(p) = AuditParams::new(theta, lo, hi, lambda) {
        s.params = p;
    }
}

#[component]
pub fn Controls(state: AppState) -> impl IntoView {
    let planners: Vec<(&'static str, &'static str)> = PlannerVariant::ALL.iter().map(|p| (p.name(), p.name())).collect();
    let envs: Vec<(&'static str, &'static str)> = EnvFilter::ALL.iter().map(|e| (e.name(), e.name())).collect();
    let removals: Vec<(&'static str, &'static str)> = RemovalOperator::ALL
        .iter()
        .map(|r| {
            (
                r.name(),
                match r {
                    RemovalOperator::Null => "null (drop the query)",
                    RemovalOperator::Zero => "zero (zeroed query)",
                    RemovalOperator::Mean => "mean query",
                    RemovalOperator::Prototype => "prototype dictionary",
                },
            )
        })
        .collect();
    let stabilities: Vec<(&'static str, &'static str)> = StabilityMode::ALL
        .iter()
        .map(|m| {
            (
                m.name(),
                match m {
                    StabilityMode::None => "none (the paper's single-frame protocol)",
                    StabilityMode::Class => "class (per-class spread across environments)",
                    StabilityMode::Rerender => "rerender (per query, the scene in every environment)",
                },
            )
        })
        .collect();
    let criteria: Vec<(&'static str, &'static str)> = [
        Criterion::Pcr,
        Criterion::InfluenceOnly,
        Criterion::PhysicsOnly,
        Criterion::InvarianceOnly,
        Criterion::RandomK,
        Criterion::ConfidenceK,
        Criterion::None,
    ]
    .iter()
    .map(|c| (c.name(), criterion_label(*c)))
    .collect();
    view! {
        <form class="controls" aria-label="Settings" on:submit=|ev| ev.prevent_default()>
            <fieldset>
                <legend>"Scenes"</legend>
                <IntField state id="seed" label="seed" min=0 max=u64::from(u32::MAX) get=|s| s.seed set=|s, v| s.seed = v />
                <IntField state id="seeds" label="seeds" min=1 max=MAX_SEEDS as u64 get=|s| s.seeds as u64 set=|s, v| s.seeds = v as usize />
                <IntField state id="scenes" label="scenes per seed" min=3 max=MAX_SCENES as u64 get=|s| s.scenes as u64 set=|s, v| s.scenes = v as usize />
                <Choice state id="planner" label="planner" options=planners get=|s| s.planner.name()
                    set=|s, v| if let Some(p) = PlannerVariant::from_name(v) { s.planner = p } />
                <Slider state id="noise" label="perception noise σ (m)" hint="Gaussian noise on positions, velocities and confidence"
                    min=0.0 max=MAX_NOISE step=0.1 get=|s| s.noise set=|s, v| s.noise = v />
                <Choice state id="env" label="show environment" options=envs get=|s| s.env.name()
                    set=|s, v| if let Some(e) = EnvFilter::from_name(v) { s.env = e } />
            </fieldset>
            <fieldset>
                <legend>"PCR"</legend>
                <Slider state id="theta" label="θ flag threshold" hint="flag when PCR > θ" min=0.0 max=1.0 step=0.01
                    get=|s| s.params.theta() set=|s, v| set_param(s, "theta", v) />
                <Slider state id="rho_lo" label="ρ_lo implausible below" hint="physics-only baseline and the CSI-ρ set" min=0.0 max=1.0 step=0.01
                    get=|s| s.params.rho_lo() set=|s, v| set_param(s, "rho_lo", v) />
                <Slider state id="rho_hi" label="ρ_hi protected from" hint="ρ ≥ ρ_hi: never flagged (hard gate)" min=0.0 max=1.0 step=0.01
                    get=|s| s.params.rho_hi() set=|s, v| set_param(s, "rho_hi", v) />
                <Slider state id="lambda" label="λ stability weight" hint="PCR = I (1 − ρ)(1 + λσ)" min=0.0 max=3.0 step=0.05
                    get=|s| s.params.lambda() set=|s, v| set_param(s, "lambda", v) />
            </fieldset>
            <fieldset>
                <legend>"Flagging and TCM"</legend>
                <Choice state id="criterion" label="flagging criterion" options=criteria get=|s| s.criterion.name()
                    set=|s, v| if let Some(c) = Criterion::from_name(v) { s.criterion = c } />
                <Choice state id="removal" label="TCM removal operator" options=removals get=|s| s.removal.name()
                    set=|s, v| if let Some(r) = RemovalOperator::from_name(v) { s.removal = r } />
                <Choice state id="stability" label="σ stability estimate" options=stabilities get=|s| s.stability.name()
                    set=|s, v| if let Some(m) = StabilityMode::from_name(v) { s.stability = m } />
            </fieldset>
        </form>
    }
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn a_value_between_the_steps_is_shown_whole() {
        assert_eq!(shown(0.5), "0.50");
        assert_eq!(shown(0.35), "0.35");
        assert_eq!(shown(1.05), "1.05");
        assert_eq!(shown(0.537), "0.537", "the run uses 0.537, not 0.54");
        assert_eq!(shown(1.0 / 3.0), "0.3333333333333333");
    }
}
