//! What every handler shares.

use std::sync::Arc;

use tokio::sync::watch;

use super::models::Catalog;
use super::runs::Runner;
use super::store::Store;
use crate::settings::Limits;

/// The API's shared state.
#[derive(Debug)]
pub struct ApiState {
    pub store: Arc<Store>,
    pub catalog: Arc<Catalog>,
    pub runner: Arc<Runner>,
    pub limits: Limits,
    /// Required as `Authorization: Bearer <token>` when set.
    pub token: Option<String>,
    /// Flips to true when the server stops: open streams end.
    pub shutdown: watch::Receiver<bool>,
}
