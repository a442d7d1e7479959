//! `--config FILE.toml`: a run described in a file (docs/config.md). Every flag of the command
//! is a key, grouped in tables that follow the help (`[plant]`, `[world]`, `[critic]`,
//! `[trigger]`, `[loop]`, `[faults]`, `[hosts]`, `[fleet]`, `[bench]`); the file's keys become
//! the command's flags, put before those given on the command line, and a flag given on the
//! command line replaces the file's key of the same name. `--print-config` prints the
//! effective configuration as TOML (each value with where it came from) and exits; fed back
//! with `--config`, it gives the same run. Paths in the file (`plant`, `world`, `gain`) are
//! relative to the file.

use std::ffi::OsString;
use std::path::{Path, PathBuf};

use std::sync::OnceLock;

use clap::parser::ValueSource;
use clap::{ArgAction, ArgMatches, Command};

/// Largest run file read, bytes.
pub const MAX_BYTES: u64 = 1 << 20;

/// The commands that take `--config`.
pub const COMMANDS: [&str; 10] = [
    "sim",
    "sweep",
    "robust",
    "train",
    "demo",
    "fleet",
    "bench",
    "sensor",
    "controller",
    "actuator",
];

/// The tables, in the order `--print-config` writes them.
pub const TABLES: [&str; 9] = [
    "plant", "world", "critic", "trigger", "loop", "faults", "hosts", "fleet", "bench",
];

/// The table a flag belongs to (what `--print-config` writes it under).
pub fn table_of(cmd: &str, flag: &str) -> &'static str {
    match flag {
        "plant" | "basis" | "region" | "states" | "init" => "plant",
        "world" | "world-cmd" | "noise" | "seed" | "push" | "x0" | "mismatch" | "noises" => "world",
        "critic" | "gain" | "extrapolate" | "irl-b" | "u-max" => "critic",
        "trigger" | "predict" | "check-period" | "beta" | "theta" | "delta" | "lambda" | "period" | "sigma"
        | "cost-budget" | "epsilon" | "max-interval" | "min-interval" | "event-check" | "grid" | "no-grid"
        | "guard-period" | "deltas" | "sigmas" | "check-periods" | "betas" | "triggers" => "trigger",
        "fault" | "restart" | "safe" | "checkpoint" | "resume" | "supervised" => "faults",
        "hosts" => "hosts",
        "loops" | "controllers" | "sync" | "find-max" | "max-loops" | "max-p99-ms" => "fleet",
        _ if cmd == "bench" => "bench",
        _ => "loop",
    }
}

/// Flags that are not run settings: the file may not set them.
const NOT_KEYS: [&str; 2] = ["help", "version"];

/// Where a key of the file is: `FILE:LINE:COL`.
#[derive(Debug, Clone)]
struct At {
    file: String,
    line: usize,
    col: usize,
}

impl std::fmt::Display for At {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}:{}", self.file, self.line, self.col)
    }
}

fn at(file: &str, text: &str, offset: usize) -> At {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    At {
        file: file.to_string(),
        line,
        col,
    }
}

/// What the command line became: the arguments clap parses, whether to print the
/// configuration, and which flags came from the file (for `--print-config`).
#[derive(Debug, Default)]
pub struct Expanded {
    /// The arguments, the file's flags first after the subcommand.
    pub argv: Vec<OsString>,
    /// `--print-config` was given.
    pub print: bool,
    /// The file, if any.
    pub file: Option<PathBuf>,
    /// Flags the file set (and the command line did not), with where.
    pub from_file: Vec<String>,
    /// `FILE:LINE:COL` of each of `from_file`.
    pub at: Vec<String>,
}

/// The command's long flags with their actions and delimiters.
fn flags(cmd: &Command) -> Vec<(String, ArgAction, bool, bool)> {
    cmd.get_arguments()
        .filter_map(|a| {
            let long = a.get_long()?.to_string();
            let delimited = a.get_value_delimiter().is_some();
            let takes = matches!(a.get_action(), ArgAction::Set | ArgAction::Append);
            Some((long, a.get_action().clone(), delimited, takes))
        })
        .collect()
}

/// Take `--config FILE` and `--print-config` out of `argv` and put the file's flags in.
/// Errors are one line (exit 2 for the caller).
pub fn expand(argv: Vec<OsString>, root: &Command) -> Result<Expanded, String> {
    let sub = argv.get(1).and_then(|s| s.to_str()).unwrap_or("").to_string();
    let mut rest: Vec<OsString> = Vec::new();
    let mut file: Option<String> = None;
    let mut print = false;
    let mut it = argv.iter().skip(2);
    while let Some(a) = it.next() {
        match a.to_str() {
            Some("--") => {
                rest.push(a.clone());
                rest.extend(it.by_ref().cloned());
            }
            Some("--config") => match it.next() {
                Some(v) if file.is_none() => file = Some(v.to_string_lossy().to_string()),
                Some(_) => return Err("--config: given twice; give one run file".into()),
                None => return Err("--config: needs a file (--config FILE.toml)".into()),
            },
            Some(s) if s.starts_with("--config=") => {
                if file.is_some() {
                    return Err("--config: given twice; give one run file".into());
                }
                file = Some(s["--config=".len()..].to_string());
            }
            Some("--print-config") => print = true,
            _ => rest.push(a.clone()),
        }
    }
    if file.is_none() && !print {
        return Ok(Expanded {
            argv,
            ..Expanded::default()
        });
    }
    if !COMMANDS.contains(&sub.as_str()) {
        let what = if file.is_some() { "--config" } else { "--print-config" };
        return Err(format!(
            "{what}: applies to {}, not to `kairos {}`",
            COMMANDS.join(", "),
            if sub.is_empty() { "(no command)" } else { &sub }
        ));
    }
    let cmd = root
        .find_subcommand(&sub)
        .ok_or_else(|| format!("unknown command '{sub}'"))?;
    let mut out = Expanded {
        print,
        ..Expanded::default()
    };
    let mut head = vec![argv[0].clone(), argv[1].clone()];
    if let Some(f) = &file {
        let given: Vec<String> = rest
            .iter()
            .filter_map(|a| a.to_str())
            .take_while(|a| *a != "--")
            .filter_map(|a| a.strip_prefix("--"))
            .map(|a| a.split('=').next().unwrap_or(a).to_string())
            .collect();
        let (args, set) = file_args(f, &sub, (root, cmd), &given)?;
        head.extend(args);
        (out.from_file, out.at) = set.into_iter().unzip();
        out.file = Some(PathBuf::from(f));
    }
    head.extend(rest);
    out.argv = head;
    Ok(out)
}

/// Read a run file: a regular file of at most [`MAX_BYTES`], UTF-8.
fn read(path: &str) -> Result<String, String> {
    let shown = kairos_core::error::printable(path);
    let md = std::fs::metadata(path).map_err(|e| format!("--config: cannot read '{shown}': {e}"))?;
    if !md.is_file() {
        return Err(format!(
            "--config: '{shown}' is not a regular file (a directory, FIFO or device is not read)"
        ));
    }
    if md.len() > MAX_BYTES {
        return Err(format!(
            "--config: '{shown}' is larger than {MAX_BYTES} bytes ({} bytes)",
            md.len()
        ));
    }
    let bytes = std::fs::read(path).map_err(|e| format!("--config: cannot read '{shown}': {e}"))?;
    String::from_utf8(bytes).map_err(|_| format!("--config: '{shown}' is not UTF-8 text"))
}

/// The file's flags for command `sub`, skipping those `given` on the command line; and the
/// names of the flags it set.
fn file_args(
    path: &str,
    sub: &str,
    (root, cmd): (&Command, &Command),
    given: &[String],
) -> Result<(Vec<OsString>, Vec<Located>), String> {
    let text = read(path)?;
    let shown = kairos_core::error::printable(path);
    let doc = toml::de::DeTable::parse(&text).map_err(|e| {
        let where_ = e
            .span()
            .map(|s| at(&shown, &text, s.start).to_string())
            .unwrap_or(shown.clone());
        format!("{where_}: {}", e.message().lines().next().unwrap_or("invalid TOML"))
    })?;
    let values: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| format!("{shown}: {}", e.message()))?;
    let base = Path::new(path).parent().map(Path::to_path_buf).unwrap_or_default();
    let known = flags(cmd);
    let mut args = Vec::new();
    let mut set = Vec::new();
    for (k, v) in doc.get_ref().iter() {
        let key = k.get_ref().to_string();
        let here = at(&shown, &text, k.span().start);
        match v.get_ref() {
            toml::de::DeValue::Table(t) => {
                if !TABLES.contains(&key.as_str()) {
                    return Err(format!(
                        "{here}: unknown table [{key}] (tables: {})",
                        TABLES.map(|t| format!("[{t}]")).join(", ")
                    ));
                }
                for (k2, _) in t.iter() {
                    let name = k2.get_ref().to_string();
                    let here = at(&shown, &text, k2.span().start);
                    let value = &values[&key][&name];
                    push_key(
                        &mut args,
                        &mut set,
                        (sub, &known, given, root),
                        &key,
                        &name,
                        value,
                        &here,
                        &base,
                    )?;
                }
            }
            _ => {
                let value = &values[&key];
                push_key(
                    &mut args,
                    &mut set,
                    (sub, &known, given, root),
                    "",
                    &key,
                    value,
                    &here,
                    &base,
                )?;
            }
        }
    }
    Ok((args, set))
}

/// A flag the file set and where (`FILE:LINE:COL`).
type Located = (String, String);

type Known<'a> = (
    &'a str,
    &'a [(String, ArgAction, bool, bool)],
    &'a [String],
    &'a Command,
);

/// One key as flags.
#[allow(clippy::too_many_arguments)]
fn push_key(
    args: &mut Vec<OsString>,
    set: &mut Vec<Located>,
    (sub, known, given, root): Known,
    table: &str,
    key: &str,
    value: &toml::Value,
    here: &At,
    base: &Path,
) -> Result<(), String> {
    // `[plant.inline]` / `[world.inline]`: a plant file in the run file.
    let (key, inline) = match (table, key) {
        ("plant" | "world", "inline") => (table, true),
        _ => (key, false),
    };
    let flag = key.replace('_', "-");
    let shown_key = match (table, inline) {
        (_, true) => format!("{table}.inline"),
        ("", _) => key.to_string(),
        _ => format!("{table}.{key}"),
    };
    let Some((_, action, delimited, takes)) = known.iter().find(|(l, ..)| *l == flag) else {
        let belongs = if table.is_empty() {
            String::new()
        } else {
            format!(" ([{table}])")
        };
        return Err(if is_any_flag(root, &flag) {
            format!("{here}: key '{shown_key}'{belongs} does not apply to `kairos {sub}`")
        } else {
            format!("{here}: unknown key '{shown_key}' (keys are the flags of `kairos {sub} --help`, without the --)")
        });
    };
    if NOT_KEYS.contains(&flag.as_str()) {
        return Err(format!("{here}: key '{shown_key}' is not a run setting"));
    }
    if !table.is_empty() && table_of(sub, &flag) != table {
        return Err(format!(
            "{here}: key '{shown_key}' belongs in [{}], not [{table}]",
            table_of(sub, &flag)
        ));
    }
    // The command line's flag, or its negation (`--no-grid` against the file's `grid`), wins.
    let negation = match flag.strip_prefix("no-") {
        Some(f) => f.to_string(),
        None => format!("no-{flag}"),
    };
    if given.contains(&flag) || given.contains(&negation) {
        // The command line's flag wins.
        return Ok(());
    }
    if inline {
        args.push(format!("--{flag}={}", inline_plant(value, here, &shown_key)?).into());
        set.push((flag, here.to_string()));
        return Ok(());
    }
    let scalar = |v: &toml::Value| -> Result<String, String> {
        match v {
            toml::Value::String(s) => Ok(if matches!(flag.as_str(), "plant" | "world" | "gain") {
                relative_to(base, s)
            } else {
                s.clone()
            }),
            toml::Value::Integer(i) => Ok(i.to_string()),
            toml::Value::Float(f) => Ok(format!("{f:?}")),
            toml::Value::Boolean(b) => Ok(b.to_string()),
            _ => Err(format!(
                "{here}: key '{shown_key}': expected a number, a string or a boolean"
            )),
        }
    };
    match (value, takes) {
        (toml::Value::Boolean(b), false) => {
            if *b {
                args.push(format!("--{flag}").into());
            }
        }
        (_, false) => return Err(format!("{here}: key '{shown_key}': expected true or false")),
        (toml::Value::Array(items), true) if *delimited => {
            let v: Vec<String> = items.iter().map(scalar).collect::<Result<_, _>>()?;
            args.push(format!("--{flag}={}", v.join(",")).into());
        }
        (toml::Value::Array(items), true) if matches!(action, ArgAction::Append) => {
            for i in items {
                args.push(format!("--{flag}={}", scalar(i)?).into());
            }
        }
        (toml::Value::Array(_), true) => {
            return Err(format!("{here}: key '{shown_key}': expects one value, not a list"))
        }
        (v, true) => args.push(format!("--{flag}={}", scalar(v)?).into()),
    }
    set.push((flag, here.to_string()));
    Ok(())
}

/// Whether `flag` is a flag of any command that takes `--config`.
fn is_any_flag(root: &Command, flag: &str) -> bool {
    COMMANDS.iter().any(|c| {
        root.find_subcommand(c)
            .is_some_and(|s| s.get_arguments().any(|a| a.get_long() == Some(flag)))
    })
}

/// A path of the file, relative to the file's directory (a preset's name, or a spec with
/// parameter changes on a preset, is kept as it is).
fn relative_to(base: &Path, s: &str) -> String {
    let (path, tail) = match s.rfind(':') {
        Some(i) if !Path::new(s).exists() => (&s[..i], &s[i..]),
        _ => (s, ""),
    };
    // `external` (the world process's, docs/world.md) is a name too.
    if matches!(path.to_ascii_lowercase().as_str(), "pendulum" | "crane" | "external") || Path::new(path).is_absolute()
    {
        return s.to_string();
    }
    format!("{}{tail}", base.join(path).display())
}

/// The effective configuration of `matches` (the subcommand's) as TOML: every flag with a
/// value, by table, each with a comment saying where it came from. Paths are absolute, so the
/// file can be fed back from anywhere.
pub fn print(sub: &str, cmd: &Command, m: &ArgMatches, exp: &Expanded) -> String {
    let mut by_table: Vec<(&str, Vec<String>)> = TABLES.iter().map(|t| (*t, Vec::new())).collect();
    let file = exp
        .file
        .as_ref()
        .map(|f| kairos_core::error::printable(&f.display().to_string()));
    for a in cmd.get_arguments() {
        let Some(long) = a.get_long() else { continue };
        // Where the output goes is not the run: a file fed back must not write over the
        // directory it came from.
        if NOT_KEYS.contains(&long) || matches!(long, "out" | "json") {
            continue;
        }
        let id = a.get_id().as_str();
        let source = m.value_source(id);
        let Some(source) = source else { continue };
        let from = match source {
            ValueSource::DefaultValue => "default".to_string(),
            _ if exp.from_file.iter().any(|f| f == long) => file.clone().unwrap_or_default(),
            _ => "flag".to_string(),
        };
        let value = match a.get_action() {
            ArgAction::SetTrue => match m.get_flag(id) {
                true => "true".to_string(),
                false if source == ValueSource::DefaultValue => continue,
                false => "false".to_string(),
            },
            _ => {
                let raw: Vec<String> = m
                    .get_raw(id)
                    .map(|v| v.map(|s| s.to_string_lossy().to_string()).collect())
                    .unwrap_or_default();
                let one = |s: &str| toml_value(long, s);
                match (
                    raw.len(),
                    a.get_value_delimiter().is_some() || matches!(a.get_action(), ArgAction::Append),
                ) {
                    (0, _) => continue,
                    (1, false) => one(&raw[0]),
                    _ => format!("[{}]", raw.iter().map(|s| one(s)).collect::<Vec<_>>().join(", ")),
                }
            }
        };
        let key = long.replace('-', "_");
        let line = format!("{key} = {value}   # {from}");
        let t = table_of(sub, long);
        if let Some((_, lines)) = by_table.iter_mut().find(|(name, _)| *name == t) {
            lines.push(line);
        }
    }
    let mut s = format!("# kairos {sub}: the effective configuration (kairos {sub} --config FILE runs it)\n");
    for (t, lines) in by_table.into_iter().filter(|(_, l)| !l.is_empty()) {
        s.push_str(&format!("\n[{t}]\n"));
        for l in lines {
            s.push_str(&l);
            s.push('\n');
        }
    }
    s
}

/// One value as TOML: a number as itself, anything else a string (paths made absolute).
fn toml_value(flag: &str, s: &str) -> String {
    // A number only when TOML writes it back as given (`007`, `1e3`, a u64 past i64 and a
    // run id of digits stay strings: the flag parses them from the string alike).
    if s.parse::<i64>().is_ok_and(|i| i.to_string() == s) {
        return s.to_string();
    }
    if s.parse::<f64>().is_ok_and(|v| v.is_finite() && format!("{v:?}") == s) {
        return s.to_string();
    }
    let s = if matches!(flag, "plant" | "world" | "gain" | "out" | "root") {
        absolute(s)
    } else {
        s.to_string()
    };
    toml::Value::String(s).to_string()
}

fn absolute(s: &str) -> String {
    // A preset's name (with or without parameter changes) is a name, whatever the directory holds.
    let name = s.split(':').next().unwrap_or(s).to_ascii_lowercase();
    if matches!(name.as_str(), "pendulum" | "crane" | "external") {
        return s.to_string();
    }
    let (path, tail) = match s.rfind(':') {
        Some(i) if !Path::new(s).exists() => (&s[..i], &s[i..]),
        _ => (s, ""),
    };
    if !Path::new(path).exists() || Path::new(path).is_absolute() {
        return s.to_string();
    }
    match std::env::current_dir() {
        Ok(d) => format!("{}{tail}", d.join(path).display()),
        Err(_) => s.to_string(),
    }
}

/// A clap error about a flag the file set, said at the file's key: `FILE:LINE:COL: key 'k': …`.
pub fn locate(exp: &Expanded, e: &clap::Error, line: &str) -> String {
    use clap::error::{ContextKind, ContextValue};
    let Some(ContextValue::String(arg)) = e.get(ContextKind::InvalidArg) else {
        return line.to_string();
    };
    let flag = arg.trim_start_matches('-').split([' ', '=']).next().unwrap_or("");
    match exp.from_file.iter().position(|f| f == flag) {
        Some(i) => format!("{}: key '{}': {line}", exp.at[i], flag.replace('-', "_")),
        None => line.to_string(),
    }
}

/// The run's effective configuration (what `--print-config` prints), once parsed.
static EFFECTIVE: OnceLock<String> = OnceLock::new();

/// Keep the effective configuration of this run (reports carry it; `--out` writes it).
pub fn set_effective(toml: String) {
    let _ = EFFECTIVE.set(toml);
}

/// The effective configuration as TOML, for a command that takes `--config`.
pub fn effective_toml() -> Option<&'static str> {
    EFFECTIVE.get().map(String::as_str)
}

/// The effective configuration as a JSON object of tables.
pub fn config_json() -> Option<serde_json::Value> {
    effective_toml()
        .and_then(|t| t.parse::<toml::Table>().ok())
        .and_then(|t| serde_json::to_value(t).ok())
}

/// `v` (a JSON report) with its `config`: the effective configuration as an object.
pub fn with_config(mut v: serde_json::Value) -> serde_json::Value {
    let config = config_json();
    if let (Some(o), Some(c)) = (v.as_object_mut(), config) {
        o.insert("config".into(), c);
    }
    v
}

/// A refusal that names a flag the file set (`--sigma: must be ≥ 0, got -1`), said at the
/// file's key: `FILE:LINE:COL: key 'sigma': --sigma: …`.
pub fn locate_msg(exp: &Expanded, msg: &str) -> String {
    let flag = msg
        .strip_prefix("--")
        .and_then(|m| m.split([':', ' ']).next())
        .unwrap_or("");
    match exp.from_file.iter().position(|f| f == flag) {
        Some(i) => format!("{}: key '{}': {msg}", exp.at[i], flag.replace('-', "_")),
        None => msg.to_string(),
    }
}

/// An inline plant (`[plant.inline]`: a plant file's tables in the run file), written once, by
/// its content, to a private directory of this user (`$TMPDIR/kairos-plants-UID/HASH.toml`,
/// 0700) and named by that path, so that every process of the run reads the same file.
fn inline_plant(value: &toml::Value, here: &At, shown_key: &str) -> Result<String, String> {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let toml::Value::Table(t) = value else {
        return Err(format!(
            "{here}: key '{shown_key}': an inline plant is a table ([{shown_key}] with name, x0 and [{shown_key}.dynamics] or [{shown_key}.linear])"
        ));
    };
    let text = toml::to_string(t).map_err(|e| format!("{here}: key '{shown_key}': {e}"))?;
    let mut h = kairos_core::hash::TrajectoryHash::default();
    text.bytes().for_each(|b| h.word(u64::from(b)));
    // SAFETY: getuid has no failure mode.
    let uid = unsafe { libc::getuid() };
    let dir = std::env::temp_dir().join(format!("kairos-plants-{uid}"));
    let fail = |e: std::io::Error| {
        format!(
            "{here}: key '{shown_key}': cannot write the inline plant to {}: {e}",
            dir.display()
        )
    };
    if let Err(e) = std::fs::create_dir(&dir) {
        if e.kind() != std::io::ErrorKind::AlreadyExists {
            return Err(fail(e));
        }
    }
    // Ours, a directory (not a link to one), and private.
    let md = std::fs::symlink_metadata(&dir).map_err(fail)?;
    if !md.is_dir() || md.uid() != uid {
        return Err(format!(
            "{here}: key '{shown_key}': {} is not a directory of this user",
            dir.display()
        ));
    }
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).map_err(fail)?;
    let path = dir.join(format!("{}.toml", h.hex()));
    if !path.is_file() {
        let tmp = dir.join(format!(".{}.{}", h.hex(), std::process::id()));
        std::fs::write(&tmp, &text)
            .and_then(|_| std::fs::rename(&tmp, &path))
            .map_err(fail)?;
    }
    Ok(path.display().to_string())
}
