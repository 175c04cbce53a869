//! The Zenoh side: session, subscribers, liveliness token, publishers, and the worker
//! thread that feeds the [`Engine`].
//!
//! Subscriber callbacks only copy the payload into one bounded channel, in arrival order
//! (poses and control messages of a target share it, so an end-of-run can never overtake
//! the poses before it). When the worker falls behind, the channel fills and the callbacks
//! block, which pushes back through Zenoh's reliable, blocking transport to the publisher:
//! the simulator slows down instead of messages being dropped.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender};
use std::sync::Arc;
use std::time::{Duration, Instant};

use relnav_wire::TargetId;
use tracing::{error, info, warn};
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use crate::cli::Args;
use crate::engine::{Engine, Inbound, OutChannel, Outgoing, Totals};

/// Capacity of the channel between the subscriber callbacks and the worker.
const INBOX_CAPACITY: usize = 8192;
/// How often the worker wakes up without input (end-of-run deadlines, stop flag).
const POLL: Duration = Duration::from_millis(20);

struct Incoming {
    channel: Inbound,
    key_target: String,
    payload: Vec<u8>,
}

/// The target chunk of `<prefix>/<target>/...`.
fn key_target<'a>(prefix: &str, key: &'a str) -> &'a str {
    key.strip_prefix(prefix).and_then(|k| k.strip_prefix('/')).and_then(|k| k.split('/').next()).unwrap_or("")
}

/// Why the estimator stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// SIGINT or SIGTERM.
    Signal,
    /// An end-of-run message asked for it.
    EndOfRun,
}

/// Open the session, serve until a signal or a shutdown end-of-run, close cleanly.
pub async fn serve(args: Args) -> Result<(StopReason, Totals), String> {
    let config = args.zenoh_config()?;
    let session = zenoh::open(config).await.map_err(|e| format!("cannot open the Zenoh session: {e}"))?;
    info!(zid = %session.zid(), mode = ?args.mode, listen = ?args.listen, connect = ?args.connect, "zenoh session open");

    let (tx, rx) = sync_channel::<Incoming>(INBOX_CAPACITY);
    let scopes: Vec<String> = if args.targets.is_empty() { vec!["*".into()] } else { args.targets.clone() };
    let mut subscribers = Vec::new();
    for scope in &scopes {
        for (leaf, channel) in [("camera/pose", Inbound::Pose), ("control", Inbound::Control)] {
            let key = format!("{}/{scope}/{leaf}", args.prefix);
            let tx: SyncSender<Incoming> = tx.clone();
            let prefix = args.prefix.clone();
            let sub = session
                .declare_subscriber(&key)
                .callback(move |s: Sample| {
                    let key_target = key_target(&prefix, s.key_expr().as_str()).to_string();
                    let payload = s.payload().to_bytes().into_owned();
                    // Blocks when the worker is behind (back-pressure); fails only at shutdown.
                    let _ = tx.send(Incoming { channel, key_target, payload });
                })
                .await
                .map_err(|e| format!("cannot subscribe to {key}: {e}"))?;
            info!(key, "subscribed");
            subscribers.push(sub);
        }
    }
    drop(tx);

    let stop = Arc::new(AtomicBool::new(false));
    let (done_tx, done_rx) = tokio::sync::oneshot::channel::<()>();
    let worker = {
        let session = session.clone();
        let stop = stop.clone();
        let engine = Engine::new(args.max_targets, Duration::from_secs_f64(args.end_of_run_wait_s));
        let prefix = args.prefix.clone();
        let express = !args.batching;
        std::thread::Builder::new()
            .name("relnav-worker".into())
            .spawn(move || {
                let totals = work(&session, &prefix, express, rx, engine, &stop);
                let _ = done_tx.send(());
                totals
            })
            .map_err(|e| format!("cannot start the worker thread: {e}"))?
    };

    let token_key = format!("{}/estimator/{}", args.prefix, args.id);
    let token = session
        .liveliness()
        .declare_token(&token_key)
        .await
        .map_err(|e| format!("cannot declare the liveliness token {token_key}: {e}"))?;
    info!(token = token_key, "ready");

    let mut sigterm = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .map_err(|e| format!("cannot install the SIGTERM handler: {e}"))?;
    let mut done_rx = done_rx;
    let reason = tokio::select! {
        _ = tokio::signal::ctrl_c() => { info!("SIGINT: stopping"); StopReason::Signal }
        _ = sigterm.recv() => { info!("SIGTERM: stopping"); StopReason::Signal }
        _ = &mut done_rx => { info!("end of run asked for shutdown: stopping"); StopReason::EndOfRun }
    };
    // Stop taking input, let the worker close the open runs and publish their statuses.
    stop.store(true, Ordering::SeqCst);
    if let Err(e) = token.undeclare().await {
        warn!("liveliness token undeclare failed: {e}");
    }
    for s in subscribers {
        if let Err(e) = s.undeclare().await {
            warn!("subscriber undeclare failed: {e}");
        }
    }
    let totals = tokio::task::spawn_blocking(move || worker.join())
        .await
        .map_err(|e| format!("worker join failed: {e}"))?
        .map_err(|_| "the worker thread panicked".to_string())?;
    // Give the transport a moment to flush the last statuses before the session goes.
    tokio::time::sleep(Duration::from_millis(100)).await;
    session.close().await.map_err(|e| format!("closing the Zenoh session failed: {e}"))?;
    Ok((reason, totals))
}

fn work(session: &Session, prefix: &str, express: bool, rx: Receiver<Incoming>, mut engine: Engine, stop: &AtomicBool) -> Totals {
    let mut publishers: HashMap<(TargetId, OutChannel), Publisher<'static>> = HashMap::new();
    let mut publish = |outs: Vec<Outgoing>| {
        for o in outs {
            let key = (o.target, o.channel);
            if !publishers.contains_key(&key) {
                let k = format!("{prefix}/{}/estimate/{}", o.target, o.channel.leaf());
                match session
                    .declare_publisher(k.clone())
                    .congestion_control(CongestionControl::Block)
                    .express(express)
                    .wait()
                {
                    Ok(p) => {
                        publishers.insert(key, p);
                    }
                    Err(e) => {
                        error!(key = k, "cannot declare publisher: {e}");
                        continue;
                    }
                }
            }
            if let Err(e) = publishers[&key].put(o.bytes).wait() {
                error!(target = %o.target, channel = o.channel.leaf(), "put failed: {e}");
            }
        }
    };
    loop {
        match rx.recv_timeout(POLL) {
            Ok(m) => {
                let outs = engine.handle(m.channel, &m.key_target, &m.payload, Instant::now());
                publish(outs);
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        publish(engine.poll(Instant::now()));
        if engine.shutdown_requested() || stop.load(Ordering::SeqCst) {
            break;
        }
    }
    publish(engine.finish_all());
    let t = engine.totals();
    info!(
        received = t.received, rejected = t.rejected, estimates = t.estimates, bad_keys = t.bad_keys,
        refused_targets = t.refused_targets, "estimator totals"
    );
    t
}
