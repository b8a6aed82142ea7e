//! The startup service `cell serve`: the operator API and page, the job runner and the
//! supervision of the cell's connections.

pub mod api;
pub mod page;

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
