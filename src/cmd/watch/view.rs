//! How `kairos watch` shows what it read, on a thread of its own (so that a slow terminal or a
//! full pipe never delays the reading): a ratatui view on a terminal, a line per second off
//! one, one JSON object per line with `--json` (docs/watch.md).

use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError, Sender};
use std::thread::JoinHandle;
use std::time::Duration;

use kairos_link::RunScope;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use ratatui::layout::{Constraint, Layout};
use ratatui::widgets::{Block, Paragraph, Row, Table};
use ratatui::Frame;

use super::stats::{Count, Snapshot};

/// The viewer asked to leave (q, Esc or Ctrl-C on the terminal view).
static QUIT: AtomicBool = AtomicBool::new(false);

/// Whether the viewer asked to leave.
pub fn quit_requested() -> bool {
    QUIT.load(Ordering::Relaxed)
}

/// What the reading side hands the view.
pub enum Msg {
    /// The run's configuration, as its roles claimed it (one line).
    Config(String),
    /// A snapshot to show.
    Show(Box<Snapshot>),
}

/// How to show.
#[derive(Debug, Clone, Copy)]
pub enum Mode {
    /// One JSON object per line.
    Json,
    /// One text line per second.
    Text,
    /// The terminal view.
    Tui,
}

impl Mode {
    /// `--json`, else the terminal view when stdout is a terminal, else text lines.
    pub fn pick(json: bool) -> Mode {
        match (json, std::io::stdout().is_terminal()) {
            (true, _) => Mode::Json,
            (false, true) => Mode::Tui,
            (false, false) => Mode::Text,
        }
    }
}

/// Start the view; it ends when the sender is dropped.
pub fn start(mode: Mode) -> (Sender<Msg>, JoinHandle<()>) {
    let (tx, rx) = channel();
    let h = std::thread::spawn(move || match mode {
        Mode::Json => lines(rx, |s| serde_json::to_string(s).unwrap_or_default()),
        Mode::Text => lines(rx, text_line),
        Mode::Tui => tui(rx),
    });
    (tx, h)
}

/// The run's plant, trigger and clock, from its roles' claims (one line for the view).
pub fn config_of(scope: &RunScope) -> String {
    let cfg = ["sensor", "controller", "actuator"]
        .iter()
        .find_map(|r| scope.claimed_config(r).filter(|c| c.is_object()));
    let Some(c) = cfg else {
        return format!("run {}", scope.run_id());
    };
    let s = |k: &str| c[k].as_str().map(str::to_string).unwrap_or_else(|| "-".into());
    format!(
        "run {}  plant {}  trigger {}  clock {} ×{}",
        scope.run_id(),
        s("plant"),
        c["trigger"].as_str().unwrap_or("the plant's default"),
        s("clock"),
        c["speed"].as_f64().map_or("-".into(), |v| format!("{v:.3}"))
    )
}

fn lines(rx: Receiver<Msg>, fmt: fn(&Snapshot) -> String) {
    let mut out = std::io::stdout().lock();
    for m in rx {
        if let Msg::Show(s) = m {
            // A closed stdout ends the printing, never the reading.
            if writeln!(out, "{}", fmt(&s)).and_then(|_| out.flush()).is_err() {
                return;
            }
        }
    }
}

fn opt(v: Option<f64>, prec: usize) -> String {
    v.map_or("-".into(), |x| format!("{x:.prec$}"))
}

/// A vector with 4 significant digits (a settled state is 1e-30, not 0.0000).
fn vec4(v: &Option<Vec<f64>>) -> String {
    let num = |x: &f64| match x.abs() {
        a if a == 0.0 || (1e-3..1e5).contains(&a) => format!("{x:.4}"),
        _ => format!("{x:.3e}"),
    };
    v.as_ref().map_or("-".into(), |v| {
        format!("[{}]", v.iter().map(num).collect::<Vec<_>>().join(", "))
    })
}

fn rate(c: &Count) -> String {
    format!("{}/s ({})", c.last_s, c.total)
}

/// One line of the text view.
pub fn text_line(s: &Snapshot) -> String {
    let lat = &s.latency_us;
    format!(
        "{} {} t {:.0}s  samples {}{}  messages {}  latency p50 {} p99 {} µs ({})  k {} t_k {} x {}  u {}  next t_k {}  cost {}  safe {}{} refused {}",
        s.run_id,
        match s.kind {
            "end" => s.reason.unwrap_or("end"),
            _ => "watch",
        },
        s.t_s,
        rate(&s.samples),
        match (s.first_k, s.missed_k) {
            (None | Some(0), 0) => String::new(),
            (k, m) => format!(" (from k {}, {m} missed)", k.unwrap_or(0)),
        },
        rate(&s.messages),
        opt(lat.p50, 0),
        opt(lat.p99, 0),
        lat.count,
        s.k.map_or("-".into(), |k| k.to_string()),
        opt(s.t_k_s, 3),
        vec4(&s.x),
        vec4(&s.u),
        opt(s.next_t_s, 3),
        opt(s.cost, 4),
        s.safe.entered,
        if s.safe.now { " (now)" } else { "" },
        s.safe.refused,
    )
}

/// The terminal view: redrawn on each snapshot; q, Esc or Ctrl-C leaves.
fn tui(rx: Receiver<Msg>) {
    let Ok(mut term) = ratatui::try_init() else {
        return lines(rx, text_line);
    };
    let (mut header, mut last) = (String::new(), None::<Snapshot>);
    loop {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(Msg::Config(h)) => header = h,
            Ok(Msg::Show(s)) => last = Some(*s),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        while event::poll(Duration::ZERO).unwrap_or(false) {
            if let Ok(Event::Key(k)) = event::read() {
                let ctrl_c = k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL);
                if k.kind == KeyEventKind::Press && (ctrl_c || matches!(k.code, KeyCode::Char('q') | KeyCode::Esc)) {
                    QUIT.store(true, Ordering::Relaxed);
                }
            }
        }
        let _ = term.draw(|f| draw(f, &header, last.as_ref()));
    }
    ratatui::restore();
    // What was last on the screen stays in the scrollback.
    if let Some(s) = last {
        println!("{}", text_line(&s));
    }
}

fn service_rows(s: &Snapshot) -> Vec<Row<'static>> {
    let v = &s.services;
    [
        ("sample", v.sample),
        ("command", v.command),
        ("schedule", v.schedule),
        ("plant", v.plant),
        ("all", s.messages),
    ]
    .into_iter()
    .map(|(name, c)| {
        Row::new(vec![
            name.to_string(),
            if c.joined { "yes" } else { "not yet" }.to_string(),
            c.last_s.to_string(),
            c.total.to_string(),
        ])
    })
    .collect()
}

fn draw(f: &mut Frame, header: &str, s: Option<&Snapshot>) {
    let [top, mid, bottom] =
        Layout::vertical([Constraint::Length(3), Constraint::Length(8), Constraint::Min(8)]).areas(f.area());
    f.render_widget(
        Paragraph::new(header.to_string()).block(Block::bordered().title(" kairos watch — q to leave ")),
        top,
    );
    let Some(s) = s else {
        f.render_widget(Paragraph::new("waiting for the first second …"), mid);
        return;
    };
    let widths = [
        Constraint::Length(10),
        Constraint::Length(9),
        Constraint::Length(10),
        Constraint::Length(10),
    ];
    let table = Table::new(service_rows(s), widths)
        .header(Row::new(vec!["service", "joined", "last s", "total"]))
        .block(Block::bordered().title(format!(" messages — roles: {} ", s.roles.join(", "))));
    f.render_widget(table, mid);
    let lat = &s.latency_us;
    let text = [
        format!(
            "k {}   t_k {} s   next t_k {} s   (seen from k {}, {} missed)",
            s.k.map_or("-".into(), |k| k.to_string()),
            opt(s.t_k_s, 3),
            opt(s.next_t_s, 3),
            s.first_k.map_or("-".into(), |k| k.to_string()),
            s.missed_k
        ),
        format!("x_k  {}", vec4(&s.x)),
        format!("u_k  {}", vec4(&s.u)),
        format!("plant x  {}", vec4(&s.plant.as_ref().map(|p| p.x.clone()))),
        format!("cost so far  {}", opt(s.cost, 4)),
        format!(
            "latency (sample → command) p50 {} µs  p99 {} µs  over {}",
            opt(lat.p50, 0),
            opt(lat.p99, 0),
            lat.count
        ),
        format!(
            "safe state: {}  entered {}  refused commands {}",
            if s.safe.now { "NOW" } else { "no" },
            s.safe.entered,
            s.safe.refused
        ),
    ];
    f.render_widget(
        Paragraph::new(text.join("\n")).block(Block::bordered().title(format!(" {} ", s.run_id))),
        bottom,
    );
}
