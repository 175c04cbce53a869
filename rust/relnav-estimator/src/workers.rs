//! Targets isolated from each other: a queue per served target and a pool of worker
//! threads, so that the work of one target can delay another only by a bounded amount.
//!
//! The receiving side ([`Dispatcher::submit`], called on Zenoh's threads) does no filter
//! work: it checks the key, looks the target up and appends the payload to that target's
//! queue (or, for a target nobody serves, decides admission: `admission.rs`). A served
//! target with work waiting is on the ready list; a worker takes it, handles up to
//! [`BATCH`] of its payloads through its state machine (`target.rs`) and publishes what
//! comes out through the target's outlet, then puts it back at the end of the ready list if
//! more wait. So:
//!
//! * a target's payloads are handled in arrival order, by one worker at a time;
//! * a slow pose (at most the per-pose compute budget, `Limits::max_substeps_per_pose`)
//!   occupies one worker; the other workers go on serving the other targets, and the
//!   receiving threads are never held (so no link stalls and drops because of it);
//! * memory is bounded: at most `max_targets` targets are served; a target holds at most
//!   `queue_per_target` payloads (and [`CONTROL_ROOM`] control messages more), all of them
//!   together `max_queued_bytes`; beyond that a payload is refused (`queue_full`) and counted;
//! * a target whose run has ended keeps its slot for `linger` (so that a simulator running
//!   one run after another keeps it), then, its queue empty, is no longer served (its slot
//!   and publishers are freed).
//!
//! A timer thread closes runs whose end-of-run wait ran out and targets silent for longer
//! than the state timeout, by queueing the event on the target (so it is handled in order
//! with its payloads).

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use relnav_wire::{Reason, TargetId};
use tracing::{info, warn};

use crate::admission::{admit, Admission};
use crate::budget::LogBudget;
use crate::limits::Limits;
use crate::outlet::{Inbound, Outlets, TargetOutlet};
use crate::refusal::Refusal;
use crate::target::{Ctx, Effects, Target};

/// Most payloads of one target handled in one turn of a worker before the others get theirs.
pub const BATCH: usize = 16;
/// Queue places beyond `queue_per_target` that only control messages may take.
pub const CONTROL_ROOM: usize = 16;
/// How often the timer looks for runs to close.
const POLL: Duration = Duration::from_millis(20);

/// Process-wide counts, logged at exit.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Totals {
    /// Payloads received on any key.
    pub received: u64,
    /// Payloads refused, on any key.
    pub rejected: u64,
    /// Estimates produced.
    pub estimates: u64,
    /// Payloads on a key whose target chunk is not a valid target id.
    pub bad_keys: u64,
    /// Configurations refused because `max_targets` targets were served already.
    pub refused_targets: u64,
    /// Payloads for targets nobody serves (no configuration yet, or its run is over).
    pub unserved: u64,
    /// Payloads longer than the longest message.
    pub too_large: u64,
    /// Payloads refused for lack of queue room.
    pub queue_full: u64,
    /// Targets closed after the state timeout (silent that long).
    pub expired_targets: u64,
    /// Warnings not logged because of the log budget.
    pub warnings_suppressed: u64,
    /// Refusals not answered because of the answer budget.
    pub answers_suppressed: u64,
}

/// How the dispatcher is set up.
#[derive(Debug, Clone)]
pub struct Settings {
    /// Most targets served at once.
    pub max_targets: usize,
    /// Longest wait after an end of run for poses in flight.
    pub end_wait: Duration,
    /// Close a target silent for longer than this (`None`: never).
    pub state_timeout: Option<Duration>,
    /// How long a target whose run has ended keeps its slot.
    pub linger: Duration,
    /// Most warnings logged a second (0: all).
    pub warnings_per_s: u32,
    /// Most refusals of unserved targets answered a second (0: all).
    pub answers_per_s: u32,
    /// Worker threads.
    pub workers: usize,
    /// The bounds of every target.
    pub limits: Limits,
}

/// One queued event of a target.
#[derive(Debug)]
enum Item {
    Payload(Inbound, Vec<u8>),
    /// A payload refused on the receiving side (too large), counted here in arrival order.
    Refused(Inbound, Reason),
    /// Its end-of-run wait may have run out.
    Tick,
    /// Close its run now (`expired`: after the state timeout; else the process exits).
    Close {
        expired: bool,
    },
}

#[derive(Debug, Default)]
struct Inbox {
    items: VecDeque<Item>,
    /// On the ready list or being handled.
    scheduled: bool,
    /// No longer served: a payload must go through admission again.
    closed: bool,
    tick_pending: bool,
    close_pending: bool,
}

/// What only the worker serving the target touches.
struct Work {
    target: Target,
    outlet: Option<Box<dyn TargetOutlet>>,
}

/// A served target.
struct Cell {
    name: TargetId,
    inbox: Mutex<Inbox>,
    work: Mutex<Work>,
    /// When a payload last arrived (ns after the dispatcher's epoch).
    last_seen_ns: AtomicU64,
    /// When its end-of-run wait runs out (ns after the epoch; `u64::MAX`: none).
    deadline_ns: AtomicU64,
    /// Since when it has had no run (ns after the epoch; `u64::MAX`: it has one).
    idle_since_ns: AtomicU64,
    /// Refusals for lack of queue room, for the worker to count in the run:
    /// `[pose key, control key]`.
    queue_full: [AtomicU64; 2],
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic while holding a lock would poison it; nothing here holds an invariant a
    // half-handled payload could break, so carry on with it.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

fn payload_len(item: &Item) -> usize {
    match item {
        Item::Payload(_, p) => p.len(),
        _ => 0,
    }
}

enum Push {
    Done,
    Closed,
    Full,
}

struct Ready {
    queue: VecDeque<Arc<Cell>>,
    stop: bool,
}

struct Inner {
    settings: Settings,
    outlets: Arc<dyn Outlets>,
    registry: Mutex<HashMap<TargetId, Arc<Cell>>>,
    ready: Mutex<Ready>,
    ready_cv: Condvar,
    queued_bytes: AtomicUsize,
    /// Items queued or being handled, over all targets.
    pending: AtomicUsize,
    totals: Mutex<Totals>,
    log: Mutex<LogBudget>,
    answers: Mutex<LogBudget>,
    intake_open: AtomicBool,
    shutdown: AtomicBool,
    on_shutdown: Box<dyn Fn() + Send + Sync>,
    epoch: Instant,
}

/// The queues, the workers and the timer (module doc).
pub struct Dispatcher {
    inner: Arc<Inner>,
    threads: Mutex<Vec<JoinHandle<()>>>,
}

impl Inner {
    fn ns(&self, t: Instant) -> u64 {
        t.saturating_duration_since(self.epoch).as_nanos() as u64
    }

    fn may_log(&self) -> bool {
        let ok = lock(&self.log).allow(Instant::now());
        if !ok {
            lock(&self.totals).warnings_suppressed += 1;
        }
        ok
    }

    fn schedule(&self, cell: Arc<Cell>) {
        lock(&self.ready).queue.push_back(cell);
        self.ready_cv.notify_one();
    }

    /// Append `item` to `cell`'s queue (bounded unless `force`) and put it on the ready list.
    fn push(&self, cell: &Arc<Cell>, item: Item, force: bool) -> Push {
        let len = payload_len(&item);
        let mut ib = lock(&cell.inbox);
        if ib.closed {
            return Push::Closed;
        }
        let limits = &self.settings.limits;
        // control messages have a little room of their own, so that the end of a run whose
        // poses filled the queue still gets in
        let room = match item {
            Item::Payload(Inbound::Pose, _) => limits.queue_per_target,
            _ => limits.queue_per_target + CONTROL_ROOM,
        };
        if !force && (ib.items.len() >= room || self.queued_bytes.load(Ordering::Relaxed) + len > limits.max_queued_bytes) {
            return Push::Full;
        }
        self.queued_bytes.fetch_add(len, Ordering::Relaxed);
        self.pending.fetch_add(1, Ordering::Relaxed);
        ib.items.push_back(item);
        if !ib.scheduled {
            ib.scheduled = true;
            drop(ib);
            self.schedule(cell.clone());
        }
        Push::Done
    }

    fn submit(&self, channel: Inbound, key_target: &str, payload: &[u8]) {
        if !self.intake_open.load(Ordering::Relaxed) {
            return;
        }
        lock(&self.totals).received += 1;
        let Ok(target) = TargetId::new(key_target) else {
            let mut t = lock(&self.totals);
            t.bad_keys += 1;
            t.rejected += 1;
            drop(t);
            if self.may_log() {
                warn!(key_target, "rejected payload: key target chunk is not a valid target id");
            }
            return;
        };
        let now = Instant::now();
        loop {
            let found = lock(&self.registry).get(&target).cloned();
            if let Some(cell) = found {
                cell.last_seen_ns.store(self.ns(now), Ordering::Relaxed);
                match self.push(&cell, Item::Payload(channel, payload.to_vec()), false) {
                    Push::Done => return,
                    Push::Closed => continue, // its run just ended: admission decides again
                    Push::Full => {
                        cell.queue_full[channel as usize].fetch_add(1, Ordering::Relaxed);
                        lock(&self.totals).queue_full += 1;
                        return self.refused(target, channel, &Refusal::QueueFull);
                    }
                }
            }
            // Not served: admission, under the registry lock (two configurations cannot both
            // take the last slot).
            let mut reg = lock(&self.registry);
            if reg.contains_key(&target) {
                continue;
            }
            let max = self.settings.max_targets;
            match admit(channel, target, payload, reg.len() < max, max) {
                Admission::Serve => {
                    let cell = Arc::new(Cell {
                        name: target,
                        inbox: Mutex::new(Inbox::default()),
                        work: Mutex::new(Work { target: Target::new(target), outlet: None }),
                        last_seen_ns: AtomicU64::new(self.ns(now)),
                        deadline_ns: AtomicU64::new(u64::MAX),
                        idle_since_ns: AtomicU64::new(u64::MAX),
                        queue_full: Default::default(),
                    });
                    reg.insert(target, cell.clone());
                    drop(reg);
                    self.push(&cell, Item::Payload(channel, payload.to_vec()), true);
                    return;
                }
                Admission::Refuse { refusal, answer } => {
                    drop(reg);
                    let mut t = lock(&self.totals);
                    t.unserved += 1;
                    t.refused_targets += u64::from(matches!(refusal, Refusal::TooManyTargets { .. }));
                    drop(t);
                    self.refused(target, channel, &refusal);
                    if let Some(a) = answer {
                        if lock(&self.answers).allow(now) {
                            self.outlets.transient(vec![a]);
                        } else {
                            lock(&self.totals).answers_suppressed += 1;
                        }
                    }
                    return;
                }
            }
        }
    }

    /// Count and log a refusal made on the receiving side.
    fn refused(&self, target: TargetId, channel: Inbound, r: &Refusal) {
        lock(&self.totals).rejected += 1;
        if self.may_log() {
            let what = if channel == Inbound::Pose { "pose" } else { "control message" };
            warn!(%target, reason = r.reason().name(), "rejected {what}: {r}");
        }
    }

    fn too_large(&self, channel: Inbound, key_target: &str, len: usize) {
        let mut t = lock(&self.totals);
        t.received += 1;
        t.too_large += 1;
        drop(t);
        let r = Refusal::TooLarge { len };
        if let Ok(target) = TargetId::new(key_target) {
            let cell = lock(&self.registry).get(&target).cloned();
            if let Some(cell) = cell {
                if let Push::Full = self.push(&cell, Item::Refused(channel, Reason::TooLarge), false) {
                    cell.queue_full[channel as usize].fetch_add(1, Ordering::Relaxed);
                }
            }
            self.refused(target, channel, &r);
        } else {
            lock(&self.totals).rejected += 1;
        }
    }

    /// A worker's life: take a ready target, handle a batch of its queue, repeat.
    fn work(&self) {
        loop {
            let cell = {
                let mut r = lock(&self.ready);
                loop {
                    if let Some(c) = r.queue.pop_front() {
                        break c;
                    }
                    if r.stop {
                        return;
                    }
                    r = self.ready_cv.wait(r).unwrap_or_else(|p| p.into_inner());
                }
            };
            self.serve(&cell);
        }
    }

    fn serve(&self, cell: &Arc<Cell>) {
        let mut work = lock(&cell.work);
        let mut handled = 0;
        let more = loop {
            if handled == BATCH {
                break true;
            }
            let item = {
                let mut ib = lock(&cell.inbox);
                match ib.items.pop_front() {
                    Some(i) => {
                        match i {
                            Item::Tick => ib.tick_pending = false,
                            Item::Close { .. } => ib.close_pending = false,
                            Item::Payload(..) | Item::Refused(..) => {}
                        }
                        i
                    }
                    None => {
                        ib.scheduled = false;
                        break false;
                    }
                }
            };
            self.queued_bytes.fetch_sub(payload_len(&item), Ordering::Relaxed);
            // the queue-full refusals up to now, before and after (so that the run that a
            // configuration in the queue starts counts them, and the end of run sees them)
            self.count_outside(cell, &mut work);
            self.handle(cell, &mut work, item);
            self.count_outside(cell, &mut work);
            self.pending.fetch_sub(1, Ordering::Relaxed);
            handled += 1;
        };
        let d = work.target.deadline().map_or(u64::MAX, |d| self.ns(d));
        cell.deadline_ns.store(d, Ordering::Relaxed);
        if work.target.serving() {
            cell.idle_since_ns.store(u64::MAX, Ordering::Relaxed);
        } else if cell.idle_since_ns.load(Ordering::Relaxed) == u64::MAX {
            cell.idle_since_ns.store(self.ns(Instant::now()), Ordering::Relaxed);
        }
        if more {
            self.schedule(cell.clone());
        } else if !work.target.serving() && (self.settings.linger.is_zero() || cell.idle_since_ns.load(Ordering::Relaxed) == 0) {
            self.retire(cell); // no lingering (or expired): free the slot now
        }
    }

    /// Count in the run the payloads the receiving side had no queue room for.
    fn count_outside(&self, cell: &Cell, work: &mut Work) {
        if !work.target.serving() {
            return; // nothing to count them in yet (or any more): they stay in the totals
        }
        for (ch, channel) in [Inbound::Pose, Inbound::Control].into_iter().enumerate() {
            let n = cell.queue_full[ch].swap(0, Ordering::Relaxed);
            for _ in 0..n {
                work.target.note_refused(channel, Reason::QueueFull);
            }
        }
    }

    fn handle(&self, cell: &Cell, work: &mut Work, item: Item) {
        let now = Instant::now();
        let may_log = || self.may_log();
        let cx = Ctx { limits: &self.settings.limits, now, end_wait: self.settings.end_wait, may_log: &may_log };
        let fx: Effects = match item {
            Item::Payload(channel, bytes) => work.target.handle(channel, &bytes, &cx),
            Item::Refused(channel, reason) => {
                work.target.note_refused(channel, reason);
                work.target.poll_complete()
            }
            Item::Tick => work.target.poll(now),
            Item::Close { expired } => {
                if expired && work.target.serving() {
                    warn!(target = %cell.name, "no payload for longer than the state timeout: run closed, state dropped");
                    lock(&self.totals).expired_targets += 1;
                }
                if expired {
                    // silent this long: no lingering, the slot is freed at once
                    cell.idle_since_ns.store(0, Ordering::Relaxed);
                }
                work.target.close()
            }
        };
        {
            let mut t = lock(&self.totals);
            t.rejected += fx.rejected;
            t.estimates += fx.estimates;
        }
        if !fx.outs.is_empty() {
            let outlets = &self.outlets;
            work.outlet.get_or_insert_with(|| outlets.for_target(cell.name)).publish(fx.outs);
        }
        if fx.shutdown && !self.shutdown.swap(true, Ordering::SeqCst) {
            info!(target = %cell.name, "end of run asked for shutdown (allowed by --allow-remote-shutdown)");
            (self.on_shutdown)();
        }
    }

    /// Stop serving a target whose run is over and whose queue is empty.
    fn retire(&self, cell: &Arc<Cell>) {
        let mut reg = lock(&self.registry);
        let mut ib = lock(&cell.inbox);
        if !ib.items.is_empty() || ib.scheduled || cell.idle_since_ns.load(Ordering::Relaxed) == u64::MAX {
            return; // a payload came in meanwhile (or a run started): its worker decides
        }
        ib.closed = true;
        if reg.get(&cell.name).is_some_and(|c| Arc::ptr_eq(c, cell)) {
            reg.remove(&cell.name);
        }
    }

    /// The timer's round: queue the due end-of-run closings and the state timeouts.
    fn poll(&self, now: Instant) {
        lock(&self.log).roll(now);
        lock(&self.answers).roll(now);
        let cells: Vec<Arc<Cell>> = lock(&self.registry).values().cloned().collect();
        let now_ns = self.ns(now);
        let timeout_ns = self.settings.state_timeout.map(|t| t.as_nanos() as u64);
        let linger_ns = self.settings.linger.as_nanos() as u64;
        for cell in cells {
            let idle = cell.idle_since_ns.load(Ordering::Relaxed);
            if idle != u64::MAX && now_ns.saturating_sub(idle) >= linger_ns {
                self.retire(&cell);
                continue;
            }
            if cell.deadline_ns.load(Ordering::Relaxed) <= now_ns {
                let due = !std::mem::replace(&mut lock(&cell.inbox).tick_pending, true);
                if due {
                    self.push(&cell, Item::Tick, true);
                }
            }
            if let Some(t) = timeout_ns {
                if now_ns.saturating_sub(cell.last_seen_ns.load(Ordering::Relaxed)) > t {
                    let due = !std::mem::replace(&mut lock(&cell.inbox).close_pending, true);
                    if due {
                        self.push(&cell, Item::Close { expired: true }, true);
                    }
                }
            }
        }
    }
}

impl Dispatcher {
    /// Start `settings.workers` workers and the timer; `on_shutdown` is called once, when an
    /// authorised end of run asks the process to exit.
    pub fn start(settings: Settings, outlets: Arc<dyn Outlets>, on_shutdown: Box<dyn Fn() + Send + Sync>) -> Self {
        let workers = settings.workers.max(1);
        let inner = Arc::new(Inner {
            log: Mutex::new(LogBudget::new(settings.warnings_per_s)),
            answers: Mutex::new(LogBudget::answers(settings.answers_per_s)),
            settings,
            outlets,
            registry: Mutex::new(HashMap::new()),
            ready: Mutex::new(Ready { queue: VecDeque::new(), stop: false }),
            ready_cv: Condvar::new(),
            queued_bytes: AtomicUsize::new(0),
            pending: AtomicUsize::new(0),
            totals: Mutex::new(Totals::default()),
            intake_open: AtomicBool::new(true),
            shutdown: AtomicBool::new(false),
            on_shutdown,
            epoch: Instant::now(),
        });
        let mut threads = Vec::new();
        for i in 0..workers {
            let w = inner.clone();
            let t = std::thread::Builder::new().name(format!("relnav-worker-{i}")).spawn(move || w.work());
            threads.push(t.expect("cannot start a worker thread"));
        }
        let timer = inner.clone();
        let t = std::thread::Builder::new().name("relnav-timer".into()).spawn(move || loop {
            std::thread::sleep(POLL);
            if lock(&timer.ready).stop {
                return;
            }
            timer.poll(Instant::now());
        });
        threads.push(t.expect("cannot start the timer thread"));
        Self { inner, threads: Mutex::new(threads) }
    }

    /// A payload that arrived on `channel` for the key's target chunk `key_target`.
    pub fn submit(&self, channel: Inbound, key_target: &str, payload: &[u8]) {
        self.inner.submit(channel, key_target, payload);
    }

    /// A payload of `len` bytes, longer than any message: counted and dropped unread.
    pub fn too_large(&self, channel: Inbound, key_target: &str, len: usize) {
        self.inner.too_large(channel, key_target, len);
    }

    /// Targets served now.
    pub fn target_count(&self) -> usize {
        lock(&self.inner.registry).len()
    }

    /// Process-wide counts.
    pub fn totals(&self) -> Totals {
        *lock(&self.inner.totals)
    }

    /// Whether an authorised end of run asked the process to exit.
    #[cfg(test)]
    pub fn shutdown_requested(&self) -> bool {
        self.inner.shutdown.load(Ordering::SeqCst)
    }

    /// Wait until every queued payload has been handled (or `timeout` passed); true if so.
    pub fn drain(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        while self.inner.pending.load(Ordering::Relaxed) > 0 {
            if Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        true
    }

    /// Stop taking payloads, close every run (final statuses out) within `timeout`, stop
    /// the threads. Returns the totals.
    pub fn finish(&self, timeout: Duration) -> Totals {
        let inner = &self.inner;
        inner.intake_open.store(false, Ordering::SeqCst);
        let cells: Vec<Arc<Cell>> = lock(&inner.registry).values().cloned().collect();
        for cell in &cells {
            inner.push(cell, Item::Close { expired: false }, true);
        }
        if !self.drain(timeout) {
            warn!(pending = inner.pending.load(Ordering::Relaxed), "not every run could be closed before the exit");
        }
        lock(&inner.ready).stop = true;
        inner.ready_cv.notify_all();
        for t in lock(&self.threads).drain(..) {
            let _ = t.join();
        }
        self.totals()
    }
}

#[cfg(test)]
#[path = "workers_tests.rs"]
mod tests;
