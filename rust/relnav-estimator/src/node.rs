//! The Zenoh side: session, subscribers, liveliness token, publishers, and the timer that
//! closes runs whose end-of-run wait has run out.
//!
//! Each payload is handled inside its subscriber callback: the engine (behind a mutex) runs
//! the filters and the estimates are put from there. No hand-over to another thread, so the
//! latency is one Zenoh hop each way plus the filters. Poses and control messages of a
//! target arrive in order over the same link, so an end-of-run cannot overtake the poses
//! before it. When the filters fall behind, the callback simply takes longer, which holds
//! Zenoh's reliable transport and, through its blocking congestion control, the publisher:
//! the simulator slows down instead of messages being dropped.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use relnav_wire::TargetId;
use tracing::{error, info, warn};
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use crate::cli::Args;
use crate::engine::{Engine, Inbound, OutChannel, Outgoing, Totals};

/// How often the timer closes runs whose end-of-run wait ran out.
const POLL: Duration = Duration::from_millis(20);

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

/// The engine and the publishers it needs, shared by the callbacks and the timer.
struct Core {
    engine: Engine,
    session: Session,
    prefix: String,
    express: bool,
    publishers: HashMap<(TargetId, OutChannel), Publisher<'static>>,
    stopping: bool,
}

impl Core {
    /// The publisher of `(target, channel)`, declared on first use.
    fn publisher(&mut self, target: TargetId, channel: OutChannel) -> Option<&Publisher<'static>> {
        let key = (target, channel);
        if !self.publishers.contains_key(&key) {
            let k = format!("{}/{}/estimate/{}", self.prefix, target, channel.leaf());
            match self
                .session
                .declare_publisher(k.clone())
                .congestion_control(CongestionControl::Block)
                .express(self.express)
                .wait()
            {
                Ok(p) => {
                    self.publishers.insert(key, p);
                }
                Err(e) => {
                    error!(key = k, "cannot declare publisher: {e}");
                    return None;
                }
            }
        }
        self.publishers.get(&key)
    }

    fn publish(&mut self, outs: Vec<Outgoing>) {
        for o in outs {
            if o.transient {
                let k = format!("{}/{}/estimate/{}", self.prefix, o.target, o.channel.leaf());
                if let Err(e) = self.session.put(&k, o.bytes).congestion_control(CongestionControl::Block).wait() {
                    error!(key = k, "put failed: {e}");
                }
                continue;
            }
            if o.channel == OutChannel::Status {
                // A status answers a configure (or ends a run): declare the target's estimate
                // publishers now, before its first pose, so that the first estimates do not
                // pay for the declarations.
                for k in relnav_wire::FilterKind::ALL {
                    self.publisher(o.target, OutChannel::Estimate(k));
                }
            }
            let Some(p) = self.publisher(o.target, o.channel) else { continue };
            if let Err(e) = p.put(o.bytes).wait() {
                error!(target = %o.target, channel = o.channel.leaf(), "put failed: {e}");
            }
        }
    }

    fn handle(&mut self, channel: Inbound, key_target: &str, payload: &[u8]) {
        if self.stopping {
            return;
        }
        let outs = self.engine.handle(channel, key_target, payload, Instant::now());
        self.publish(outs);
    }

    /// Drop the publishers of targets the engine has forgotten.
    fn drop_expired(&mut self) {
        for t in self.engine.take_expired() {
            self.publishers.retain(|(target, _), _| *target != t);
        }
    }
}

fn lock(core: &Mutex<Core>) -> std::sync::MutexGuard<'_, Core> {
    // A panic while holding the lock would poison it; the engine holds no invariant that a
    // half-handled payload could break, so carry on with it.
    core.lock().unwrap_or_else(|p| p.into_inner())
}

/// Open the session, serve until a signal or a shutdown end-of-run, close cleanly.
pub async fn serve(args: Args) -> Result<(StopReason, Totals), String> {
    // A client (or a peer told to connect) cannot open until the other end listens: retry
    // for a while, so that start-up order does not matter.
    let deadline = Instant::now() + Duration::from_secs_f64(args.open_timeout_s);
    let session = loop {
        match zenoh::open(args.zenoh_config()?).await {
            Ok(s) => break s,
            Err(e) if Instant::now() < deadline => {
                warn!("cannot open the Zenoh session yet ({e}); retrying");
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
            Err(e) => return Err(format!("cannot open the Zenoh session: {e}")),
        }
    };
    info!(zid = %session.zid(), mode = ?args.mode, listen = ?args.listen, connect = ?args.connect, "zenoh session open");

    let core = Arc::new(Mutex::new(Core {
        engine: Engine::new(args.max_targets, Duration::from_secs_f64(args.end_of_run_wait_s))
            .with_state_timeout(args.state_timeout())
            .with_warnings_per_s(args.log_warnings_per_s),
        session: session.clone(),
        prefix: args.prefix.clone(),
        express: !args.batching,
        publishers: HashMap::new(),
        stopping: false,
    }));
    let shutdown = Arc::new(tokio::sync::Notify::new());

    let scopes: Vec<String> = if args.targets.is_empty() { vec!["*".into()] } else { args.targets.clone() };
    let mut subscribers = Vec::new();
    for scope in &scopes {
        for (leaf, channel) in [("camera/pose", Inbound::Pose), ("control", Inbound::Control)] {
            let key = format!("{}/{scope}/{leaf}", args.prefix);
            let (core, prefix, shutdown) = (core.clone(), args.prefix.clone(), shutdown.clone());
            let sub = session
                .declare_subscriber(&key)
                .callback(move |s: Sample| {
                    let payload = s.payload().to_bytes();
                    let mut c = lock(&core);
                    c.handle(channel, key_target(&prefix, s.key_expr().as_str()), &payload);
                    if c.engine.shutdown_requested() {
                        shutdown.notify_one();
                    }
                })
                .await
                .map_err(|e| format!("cannot subscribe to {key}: {e}"))?;
            info!(key, "subscribed");
            subscribers.push(sub);
        }
    }

    let timer = {
        let (core, shutdown) = (core.clone(), shutdown.clone());
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(POLL);
            loop {
                tick.tick().await;
                let mut c = lock(&core);
                let outs = c.engine.poll(Instant::now());
                c.publish(outs);
                c.drop_expired();
                if c.engine.shutdown_requested() {
                    shutdown.notify_one();
                }
            }
        })
    };

    // Two tokens: `<prefix>/estimator/<id>` says an estimator of that name is up;
    // `<prefix>/estimator/<id>/<zid>` says which process it is, so that a simulator that
    // loses sight of it can tell a link that came back (same process, runs still open) from
    // a replacement (a new process: runs must be configured again). The instance token
    // goes first, so whoever sees the first sees the second.
    let instance_key = format!("{}/estimator/{}/{}", args.prefix, args.id, session.zid());
    let instance = session
        .liveliness()
        .declare_token(&instance_key)
        .await
        .map_err(|e| format!("cannot declare the liveliness token {instance_key}: {e}"))?;
    let token_key = format!("{}/estimator/{}", args.prefix, args.id);
    let token = session
        .liveliness()
        .declare_token(&token_key)
        .await
        .map_err(|e| format!("cannot declare the liveliness token {token_key}: {e}"))?;
    info!(token = token_key, instance = instance_key, "ready");

    let mut sigterm = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .map_err(|e| format!("cannot install the SIGTERM handler: {e}"))?;
    let reason = tokio::select! {
        _ = tokio::signal::ctrl_c() => { info!("SIGINT: stopping"); StopReason::Signal }
        _ = sigterm.recv() => { info!("SIGTERM: stopping"); StopReason::Signal }
        _ = shutdown.notified() => { info!("end of run asked for shutdown: stopping"); StopReason::EndOfRun }
    };
    // Stop taking input, close the open runs and publish their statuses.
    lock(&core).stopping = true;
    timer.abort();
    for t in [token, instance] {
        if let Err(e) = t.undeclare().await {
            warn!("liveliness token undeclare failed: {e}");
        }
    }
    for s in subscribers {
        if let Err(e) = s.undeclare().await {
            warn!("subscriber undeclare failed: {e}");
        }
    }
    let totals = {
        let mut c = lock(&core);
        let outs = c.engine.finish_all();
        c.publish(outs);
        let t = c.engine.totals();
        info!(
            targets = c.engine.target_count(),
            received = t.received,
            rejected = t.rejected,
            estimates = t.estimates,
            bad_keys = t.bad_keys,
            refused_targets = t.refused_targets,
            expired_targets = t.expired_targets,
            warnings_suppressed = t.warnings_suppressed,
            "estimator totals"
        );
        c.publishers.clear();
        t
    };
    // Give the transport a moment to flush the last statuses before the session goes.
    tokio::time::sleep(Duration::from_millis(100)).await;
    session.close().await.map_err(|e| format!("closing the Zenoh session failed: {e}"))?;
    Ok((reason, totals))
}
