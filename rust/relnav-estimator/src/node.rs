//! The Zenoh side: session, subscribers, liveliness tokens, publishers, and the log of every
//! transport that opens or closes (a dropped link names its peer).
//!
//! A subscriber callback (on Zenoh's receiving thread) does no filter work: a payload longer
//! than the longest message is counted and dropped unread, anything else goes to the
//! [`Dispatcher`], which queues it on its target (`workers.rs`). So a slow target can never
//! hold a link, and with it every other target on that link. The estimates and statuses of a
//! served target go out on its own publishers (blocking congestion control: when the link is
//! slow, that target's worker waits, not the receiving thread); answers to targets nobody
//! serves are one-off puts that drop rather than wait.

use std::sync::Arc;
use std::time::Duration;

use relnav_wire::{FilterKind, TargetId, MAX_MESSAGE_LEN};
use tracing::{error, info, warn};
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::sample::{Sample, SampleKind};
use zenoh::session::TransportEvent;
use zenoh::{Session, Wait};

use crate::cli::Args;
use crate::outlet::{Inbound, OutChannel, Outgoing, Outlets, TargetOutlet};
use crate::workers::{Dispatcher, Totals};

/// The target chunk of `<prefix>/<target>/...`.
fn key_target<'a>(prefix: &str, key: &'a str) -> &'a str {
    key.strip_prefix(prefix).and_then(|k| k.strip_prefix('/')).and_then(|k| k.split('/').next()).unwrap_or("")
}

/// Why the estimator stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// SIGINT or SIGTERM.
    Signal,
    /// An end-of-run message asked for it (and `--allow-remote-shutdown` allows it).
    EndOfRun,
}

/// Publishers of the served targets, one-off puts for the others.
struct ZenohOutlets {
    session: Session,
    prefix: String,
    express: bool,
}

/// The four publishers of one served target.
struct ZenohTarget {
    target: TargetId,
    /// MEKF, UKF, robust MEKF, status.
    publishers: [Option<Publisher<'static>>; 4],
}

fn channel_index(c: OutChannel) -> usize {
    match c {
        OutChannel::Estimate(FilterKind::Mekf) => 0,
        OutChannel::Estimate(FilterKind::Ukf) => 1,
        OutChannel::Estimate(FilterKind::Rmekf) => 2,
        OutChannel::Status => 3,
    }
}

impl Outlets for ZenohOutlets {
    fn for_target(&self, target: TargetId) -> Box<dyn TargetOutlet> {
        // all four at once, before the first estimate (which must not pay for them)
        let channels = [
            OutChannel::Estimate(FilterKind::Mekf),
            OutChannel::Estimate(FilterKind::Ukf),
            OutChannel::Estimate(FilterKind::Rmekf),
            OutChannel::Status,
        ];
        let publishers = channels.map(|c| {
            let k = format!("{}/{}/estimate/{}", self.prefix, target, c.leaf());
            match self
                .session
                .declare_publisher(k.clone())
                .congestion_control(CongestionControl::Block)
                .express(self.express)
                .wait()
            {
                Ok(p) => Some(p),
                Err(e) => {
                    error!(key = k, "cannot declare publisher: {e}");
                    None
                }
            }
        });
        Box::new(ZenohTarget { target, publishers })
    }

    fn transient(&self, outs: Vec<Outgoing>) {
        for o in outs {
            let k = format!("{}/{}/estimate/{}", self.prefix, o.target, o.channel.leaf());
            // on the receiving thread: drop rather than wait for a congested link
            if let Err(e) = self.session.put(&k, o.bytes).congestion_control(CongestionControl::Drop).wait() {
                warn!(key = k, "put failed: {e}");
            }
        }
    }
}

impl TargetOutlet for ZenohTarget {
    fn publish(&mut self, outs: Vec<Outgoing>) {
        for o in outs {
            let Some(p) = &self.publishers[channel_index(o.channel)] else { continue };
            if let Err(e) = p.put(o.bytes).wait() {
                error!(target = %self.target, channel = o.channel.leaf(), "put failed: {e}");
            }
        }
    }
}

/// Open the session, serve until a signal or an authorised shutdown end-of-run, close cleanly.
pub async fn serve(args: Args) -> Result<(StopReason, Totals), String> {
    // A client (or a peer told to connect) cannot open until the other end listens: retry
    // for a while, so that start-up order does not matter.
    let deadline = std::time::Instant::now() + Duration::from_secs_f64(args.open_timeout_s);
    let session = loop {
        match zenoh::open(args.zenoh_config()?).await {
            Ok(s) => break s,
            Err(e) if std::time::Instant::now() < deadline => {
                warn!("cannot open the Zenoh session yet ({e}); retrying");
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
            Err(e) => return Err(format!("cannot open the Zenoh session: {e}")),
        }
    };
    info!(zid = %session.zid(), mode = ?args.mode, listen = ?args.listen, connect = ?args.connect, "zenoh session open");

    // Every transport that opens or closes, with its peer: a link that drops (a peer gone,
    // a lease run out) is in the log with who was on the other end.
    let _transports = session
        .info()
        .transport_events_listener()
        .history(false)
        .callback(|ev: TransportEvent| {
            let t = ev.transport();
            match ev.kind() {
                SampleKind::Put => info!(peer = %t.zid(), whatami = %t.whatami(), "transport opened"),
                SampleKind::Delete => {
                    warn!(peer = %t.zid(), whatami = %t.whatami(), "transport closed: link to {} closed", t.zid())
                }
            }
        })
        .await
        .map_err(|e| format!("cannot watch the transports: {e}"))?;

    let shutdown = Arc::new(tokio::sync::Notify::new());
    let outlets = Arc::new(ZenohOutlets { session: session.clone(), prefix: args.prefix.clone(), express: !args.batching });
    let notify = shutdown.clone();
    let dispatcher = Arc::new(Dispatcher::start(args.settings(), outlets, Box::new(move || notify.notify_one())));

    let scopes: Vec<String> = if args.targets.is_empty() { vec!["*".into()] } else { args.targets.clone() };
    let mut subscribers = Vec::new();
    for scope in &scopes {
        for (leaf, channel) in [("camera/pose", Inbound::Pose), ("control", Inbound::Control)] {
            let key = format!("{}/{scope}/{leaf}", args.prefix);
            let (d, prefix) = (dispatcher.clone(), args.prefix.clone());
            let sub = session
                .declare_subscriber(&key)
                .callback(move |s: Sample| {
                    let target = key_target(&prefix, s.key_expr().as_str());
                    let len = s.payload().len();
                    if len > MAX_MESSAGE_LEN {
                        // no message is this long: drop it before copying it anywhere
                        return d.too_large(channel, target, len);
                    }
                    d.submit(channel, target, &s.payload().to_bytes());
                })
                .await
                .map_err(|e| format!("cannot subscribe to {key}: {e}"))?;
            info!(key, "subscribed");
            subscribers.push(sub);
        }
    }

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
    info!(token = token_key, instance = instance_key, workers = args.settings().workers, "ready");

    let mut sigterm = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .map_err(|e| format!("cannot install the SIGTERM handler: {e}"))?;
    let reason = tokio::select! {
        _ = tokio::signal::ctrl_c() => { info!("SIGINT: stopping"); StopReason::Signal }
        _ = sigterm.recv() => { info!("SIGTERM: stopping"); StopReason::Signal }
        _ = shutdown.notified() => { info!("end of run asked for shutdown: stopping"); StopReason::EndOfRun }
    };
    // Stop taking input, close the open runs and publish their statuses.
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
    let served = dispatcher.target_count();
    let t = tokio::task::spawn_blocking(move || dispatcher.finish(Duration::from_secs(5)))
        .await
        .map_err(|e| format!("closing the runs failed: {e}"))?;
    info!(
        targets = served,
        received = t.received,
        rejected = t.rejected,
        estimates = t.estimates,
        bad_keys = t.bad_keys,
        unserved = t.unserved,
        refused_targets = t.refused_targets,
        too_large = t.too_large,
        queue_full = t.queue_full,
        expired_targets = t.expired_targets,
        warnings_suppressed = t.warnings_suppressed,
        answers_suppressed = t.answers_suppressed,
        "estimator totals"
    );
    // Give the transport a moment to flush the last statuses before the session goes.
    tokio::time::sleep(Duration::from_millis(100)).await;
    session.close().await.map_err(|e| format!("closing the Zenoh session failed: {e}"))?;
    Ok((reason, t))
}
