//! The startup service `cell serve`: the operator API and page, the job runner and the
//! supervision of the cell's connections.
//!
//! | module | concept |
//! |---|---|
//! | [`service`] | startup in order, READY, graceful shutdown |
//! | [`connections`] | controller addresses, bring-up of dashboard / control / sensors / peripherals |
//! | [`supervise`] | watching and reconnecting every connection, the status document |
//! | [`calibration`] | is each sensor's calibration there and plausible |
//! | [`runner`] | one job at a time, journaled, abortable |
//! | [`execute`] | one job through the pipeline |
//! | [`api`], [`page`] | the HTTP API and the operator page |

pub mod api;
pub mod calibration;
pub mod connections;
pub mod execute;
pub mod page;
pub mod runner;
pub mod service;
pub mod supervise;

pub use service::{Environment, ServeConfig, ServeError, Service, ShutdownReport};

use std::net::SocketAddr;
use std::sync::Arc;

/// Binds the API on `bind` and serves it until `shutdown` resolves. Returns the bound address
/// (port 0 picks a free one) and the server task.
pub async fn serve_api(
    bind: SocketAddr,
    state: Arc<api::ApiState>,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<(SocketAddr, tokio::task::JoinHandle<std::io::Result<()>>)> {
    let listener = tokio::net::TcpListener::bind(bind).await?;
    let addr = listener.local_addr()?;
    let app = api::router(state);
    let task = tokio::spawn(async move {
        axum::serve(listener, app)
            .with_graceful_shutdown(shutdown)
            .await
    });
    Ok((addr, task))
}
