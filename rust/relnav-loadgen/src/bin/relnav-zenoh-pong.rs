//! relnav-zenoh-pong: the bare Zenoh round trip that the bus latency benchmark compares the
//! estimator with. Every payload received on `<prefix>/ping` is answered, straight from the
//! subscriber callback, with `--replies` messages of `--reply-bytes` bytes on
//! `<prefix>/pong` (defaults: the estimator's two 1368-byte estimates per pose), the first
//! 8 bytes of the ping copied into each reply so the sender can match them.

use std::time::Duration;

use clap::Parser;
use zenoh::qos::CongestionControl;
use zenoh::Wait;

/// Bare Zenoh echo for the bus benchmark.
#[derive(Debug, Parser)]
struct Args {
    /// Endpoint to listen on (repeatable).
    #[arg(long = "listen", required = true)]
    listen: Vec<String>,
    /// Key prefix.
    #[arg(long, default_value = "relnav-bench")]
    prefix: String,
    /// Replies per ping.
    #[arg(long, default_value_t = 2)]
    replies: usize,
    /// Bytes per reply (at least 8).
    #[arg(long, default_value_t = 1368)]
    reply_bytes: usize,
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> Result<(), String> {
    let args = Args::parse();
    let mut c = zenoh::Config::default();
    let list = args.listen.iter().map(|e| format!("{e:?}")).collect::<Vec<_>>().join(",");
    for (k, v) in [
        ("mode", "\"peer\"".to_string()),
        ("listen/endpoints", format!("[{list}]")),
        ("scouting/multicast/enabled", "false".into()),
        ("scouting/gossip/enabled", "false".into()),
    ] {
        c.insert_json5(k, &v).map_err(|e| format!("{k}: {e}"))?;
    }
    let session = zenoh::open(c).await.map_err(|e| e.to_string())?;
    let publisher = session
        .declare_publisher(format!("{}/pong", args.prefix))
        .congestion_control(CongestionControl::Block)
        .express(true)
        .await
        .map_err(|e| e.to_string())?;
    let (replies, n) = (args.replies, args.reply_bytes.max(8));
    let _sub = session
        .declare_subscriber(format!("{}/ping", args.prefix))
        .callback(move |s| {
            let ping = s.payload().to_bytes();
            let mut reply = vec![0u8; n];
            let k = ping.len().min(8);
            reply[..k].copy_from_slice(&ping[..k]);
            for _ in 0..replies {
                let _ = publisher.put(reply.clone()).wait();
            }
        })
        .await
        .map_err(|e| e.to_string())?;
    let _token = session.liveliness().declare_token(format!("{}/pong", args.prefix)).await.map_err(|e| e.to_string())?;
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).map_err(|e| e.to_string())?;
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = term.recv() => {}
    }
    tokio::time::sleep(Duration::from_millis(10)).await;
    session.close().await.map_err(|e| e.to_string())
}
