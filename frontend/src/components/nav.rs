//! The header's page switch: the SpurGen workbench and "Audit a planner".
//! Plain links (`?` and `?page=audit`), so each page loads with only its
//! own work: the workbench's bench worker never starts on the audit page.

use leptos::prelude::*;

/// The pages of the app.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Page {
    Workbench,
    Audit,
}

impl Page {
    /// The page a URL query asks for.
    pub fn from_query(query: &str) -> Self {
        let asks_audit = query.trim_start_matches('?').split('&').any(|kv| kv == "page=audit");
        if asks_audit { Self::Audit } else { Self::Workbench }
    }
}

#[component]
pub fn PageNav(current: Page) -> impl IntoView {
    let link = move |page: Page, href: &'static str, text: &'static str| {
        let here = current == page;
        view! {
            <a href=href class="page-link" class:current=here aria-current=here.then_some("page")>{text}</a>
        }
    };
    view! {
        <nav class="pages" aria-label="Pages">
            {link(Page::Workbench, "?", "SpurGen workbench")}
            {link(Page::Audit, "?page=audit", "Audit a planner")}
        </nav>
    }
}
