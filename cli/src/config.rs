//! Optional config files: defaults for any command's flags, from TOML.
//!
//! `faceretarget --config run.toml train bpnet --steps 500` reads `run.toml`, takes the table
//! of the command being run (`[train.bpnet]`; `[demo]`, `[eval]` …) and adds each key as the flag
//! of that name, unless the command line already gives it: the command line wins. Keys are flag
//! names (`lambda-w` or `lambda_w`); `true` turns a switch on, an array repeats a flag.
//!
//! ```toml
//! [dataset]
//! size = 64
//! frames = 3000
//!
//! [train.bpnet]
//! rig = "rigs/makehuman-arkit.toml"
//! loss = "both"
//! lr = 1e-3
//!
//! [eval]
//! rbf-poses = "31,22"
//! ablation = ["models/bp-l_w/checkpoint.ckpt", "models/bp-l_r/checkpoint.ckpt"]
//! ```
//!
//! A key the command has no flag for, or a value of the wrong kind, is an error naming the file
//! and the table.

use std::path::PathBuf;

/// The largest `--config` file read.
const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// What can go wrong with a config file.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// `--config` without a path.
    #[error("--config needs a file path")]
    MissingPath,
    /// The file could not be read.
    #[error("reading config {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Not TOML (the message has the line and column).
    #[error("config {path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// A key no flag of the command has, or a value that cannot be a flag value.
    #[error("config {path}, table [{table}]: {message}")]
    Setting {
        /// The file.
        path: PathBuf,
        /// The command's table.
        table: String,
        /// What is wrong.
        message: String,
    },
}

/// Errors on a key that is neither a table of a command that has subcommands' tables nor,
/// inside a leaf command's table, a setting (checked when that command runs): a stray top-level
/// `sample = 3` would otherwise be ignored without a word.
fn check_tables(
    table: &toml::Table,
    command: &clap::Command,
    path: &std::path::Path,
    at: &str,
) -> Result<(), ConfigError> {
    if !command.has_subcommands() {
        return Ok(());
    }
    for (key, value) in table {
        let sub = command.find_subcommand(key);
        match (sub, value.as_table()) {
            (Some(sub), Some(inner)) => check_tables(inner, sub, path, &format!("{at}{key}."))?,
            _ => {
                let tables: Vec<&str> = command.get_subcommands().map(|c| c.get_name()).collect();
                return Err(ConfigError::Setting {
                    path: path.to_path_buf(),
                    table: at.trim_end_matches('.').to_string(),
                    message: format!(
                        "`{key}` is not a command's table: settings go in [command] tables ({})",
                        tables.join(", ")
                    ),
                });
            }
        }
    }
    Ok(())
}

/// `args` (program name first) with `--config FILE` removed and the file's settings for the
/// command being run added as flags; `command` is the program's clap definition. Without
/// `--config`, `args` come back unchanged.
pub fn expand(args: Vec<String>, command: &clap::Command) -> Result<Vec<String>, ConfigError> {
    let mut args = args;
    let Some(at) = args.iter().position(|a| a == "--config" || a.starts_with("--config=")) else {
        return Ok(args);
    };
    let path = match args[at].strip_prefix("--config=") {
        Some(p) => {
            let p = PathBuf::from(p);
            args.remove(at);
            p
        }
        None => {
            if at + 1 >= args.len() {
                return Err(ConfigError::MissingPath);
            }
            let p = PathBuf::from(args.remove(at + 1));
            args.remove(at);
            p
        }
    };
    // A config is a few lines: read at most MAX_CONFIG_BYTES (`/dev/zero` is an error, not a
    // process that grows until it is killed).
    let io = |source| ConfigError::Io { path: path.clone(), source };
    let bytes =
        std::fs::File::open(&path).and_then(|f| blendshape::read_limited(f, MAX_CONFIG_BYTES)).map_err(io)?;
    let text = String::from_utf8(bytes)
        .map_err(|_| io(std::io::Error::new(std::io::ErrorKind::InvalidData, "not UTF-8 text")))?;
    let root: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| ConfigError::Parse { path: path.clone(), message: e.to_string() })?;

    check_tables(&root, command, &path, "")?;

    // The subcommand path (`train bpnet`) and where its own arguments start.
    let mut current = command;
    let mut names = Vec::new();
    let mut end = 1;
    while let Some(sub) = args.get(end).and_then(|a| current.find_subcommand(a)) {
        names.push(sub.get_name().to_string());
        current = sub;
        end += 1;
    }
    let table_name = names.join(".");
    let mut table = Some(&root);
    for name in &names {
        table = table.and_then(|t| t.get(name)).and_then(|v| v.as_table());
    }
    let Some(table) = table else { return Ok(args) };
    let setting =
        |message: String| ConfigError::Setting { path: path.clone(), table: table_name.clone(), message };
    let mut added = Vec::new();
    for (key, value) in table {
        if value.is_table() && current.find_subcommand(key).is_some() {
            continue; // a nested command's table
        }
        let flag = key.replace('_', "-");
        let Some(arg) = current.get_arguments().find(|a| a.get_long() == Some(flag.as_str())) else {
            let known: Vec<String> =
                current.get_arguments().filter_map(|a| a.get_long()).map(|l| l.to_string()).collect();
            return Err(setting(format!(
                "`{key}` is not a flag of this command (its flags: {})",
                known.join(", ")
            )));
        };
        let given = |a: &String| *a == format!("--{flag}") || a.starts_with(&format!("--{flag}="));
        if args[end..].iter().any(given) {
            continue;
        }
        let takes_value = arg.get_action().takes_values();
        let scalar = |v: &toml::Value| -> Result<String, ConfigError> {
            let text = match v {
                toml::Value::String(s) => s.clone(),
                toml::Value::Integer(i) => i.to_string(),
                toml::Value::Float(f) => f.to_string(),
                toml::Value::Boolean(b) => b.to_string(),
                other => {
                    return Err(setting(format!("`{key}` = {other}: expected a string, number or boolean")))
                }
            };
            // Parsed here as the flag parses it, so a bad value names the file and key, not a
            // flag the user never typed; only the value's own errors count (what it requires or
            // conflicts with is the whole command line's to judge).
            let alone = clap::Command::new("config")
                .no_binary_name(true)
                .args(current.get_arguments().cloned())
                .groups(current.get_groups().cloned());
            if let Err(e) = alone.try_get_matches_from([format!("--{flag}={text}")]) {
                use clap::error::ErrorKind;
                if matches!(
                    e.kind(),
                    ErrorKind::InvalidValue | ErrorKind::ValueValidation | ErrorKind::InvalidUtf8
                ) {
                    let why = e.to_string();
                    let why =
                        why.lines().next().unwrap_or_default().trim_start_matches("error: ").to_string();
                    return Err(setting(format!("`{key}` = {v}: {why}")));
                }
            }
            Ok(text)
        };
        match value {
            toml::Value::Boolean(on) if !takes_value => {
                if *on {
                    added.push(format!("--{flag}"));
                }
            }
            toml::Value::Array(items) => {
                for item in items {
                    // `--flag=value`, so a value that starts with `-` is not read as a flag.
                    added.push(format!("--{flag}={}", scalar(item)?));
                }
            }
            _ if !takes_value => {
                return Err(setting(format!("`{key}` is a switch: give it `true` or `false`")));
            }
            v => added.push(format!("--{flag}={}", scalar(v)?)),
        }
    }
    args.splice(end..end, added);
    Ok(args)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::{Arg, ArgAction, Command};

    fn program() -> Command {
        Command::new("faceretarget")
            .subcommand(
                Command::new("train").subcommand(
                    Command::new("bpnet")
                        .arg(Arg::new("steps").long("steps"))
                        .arg(Arg::new("lambda_w").long("lambda-w"))
                        .arg(Arg::new("resume").long("resume").action(ArgAction::SetTrue))
                        .arg(Arg::new("ablation").long("ablation").action(ArgAction::Append)),
                ),
            )
            .subcommand(Command::new("inspect").arg(Arg::new("rig")))
    }

    fn run(config: &str, line: &[&str]) -> Result<Vec<String>, ConfigError> {
        let dir = std::env::temp_dir().join(format!("faceretarget-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // One file per call: tests run in parallel.
        static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let path = dir.join(format!("c{}.toml", NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed)));
        std::fs::write(&path, config).unwrap();
        let mut args: Vec<String> =
            vec!["faceretarget".into(), "--config".into(), path.display().to_string()];
        args.extend(line.iter().map(|s| s.to_string()));
        expand(args, &program())
    }

    #[test]
    fn settings_become_flags_and_the_command_line_wins() {
        let config = "[train.bpnet]\nsteps = 500\nlambda_w = 0.5\nresume = true\nablation = [\"a\", \"b\"]\n";
        let args = run(config, &["train", "bpnet", "--steps", "9"]).unwrap();
        assert_eq!(
            args,
            [
                "faceretarget",
                "train",
                "bpnet",
                "--ablation=a",
                "--ablation=b",
                "--lambda-w=0.5",
                "--resume",
                "--steps",
                "9"
            ]
        );
        // Parses with the real parser too.
        let matches = program().try_get_matches_from(&args).unwrap();
        let bp = matches.subcommand_matches("train").unwrap().subcommand_matches("bpnet").unwrap();
        assert_eq!(bp.get_one::<String>("steps").unwrap(), "9");
        // Another command's table is left alone; no --config, nothing changes.
        assert_eq!(run(config, &["inspect", "x"]).unwrap(), ["faceretarget", "inspect", "x"]);
        let plain: Vec<String> = vec!["faceretarget".into(), "inspect".into()];
        assert_eq!(expand(plain.clone(), &program()).unwrap(), plain);
    }

    #[test]
    fn bad_settings_name_the_file_and_table() {
        let err = run("[train.bpnet]\nstepz = 5\n", &["train", "bpnet"]).unwrap_err().to_string();
        assert!(err.contains("[train.bpnet]") && err.contains("`stepz`") && err.contains("steps"), "{err}");
        assert!(err.contains(".toml"), "{err}");
        let err = run("[train.bpnet]\nresume = 3\n", &["train", "bpnet"]).unwrap_err().to_string();
        assert!(err.contains("switch"), "{err}");
        // A top-level setting, or a table no command has, is not silently ignored.
        let err = run("sample = 3\n[train.bpnet]\nsteps = 5\n", &["train", "bpnet"]).unwrap_err().to_string();
        assert!(err.contains("`sample` is not a command's table"), "{err}");
        let err = run("[train.bpnett]\nsteps = 5\n", &["train", "bpnet"]).unwrap_err().to_string();
        assert!(err.contains("`bpnett`") && err.contains("[train]"), "{err}");
        let err = run("[train\nsteps = 1\n", &["train", "bpnet"]).unwrap_err().to_string();
        assert!(err.contains("line 1"), "{err}");
        let missing =
            expand(vec!["faceretarget".into(), "--config".into(), "/nonexistent/c.toml".into()], &program())
                .unwrap_err();
        assert!(missing.to_string().contains("/nonexistent/c.toml"), "{missing}");
    }

    #[test]
    fn values_the_flag_cannot_take_name_the_file_and_key() {
        // The real command line: `--fps` takes a number.
        let real = <crate::args::Args as clap::CommandFactory>::command();
        let dir = std::env::temp_dir().join(format!("faceretarget-config-typed-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("c.toml");
        std::fs::write(&path, "[sample]\nfps = \"fast\"\nframes = 4\n").unwrap();
        let line = |rest: &[&str]| -> Vec<String> {
            ["faceretarget", "--config", path.to_str().unwrap()]
                .iter()
                .chain(rest)
                .map(|s| s.to_string())
                .collect()
        };
        let err = expand(line(&["sample", "--rig", "builtin:ada"]), &real).unwrap_err().to_string();
        assert!(
            err.contains("c.toml") && err.contains("[sample]") && err.contains("`fps` = \"fast\""),
            "{err}"
        );
        assert!(err.contains("invalid"), "{err}");
        // Given on the command line, the file's value is not read.
        assert!(expand(line(&["sample", "--rig", "builtin:ada", "--fps", "30"]), &real).is_ok());
        // A negative number is a value the flag refuses, not a flag.
        std::fs::write(&path, "[sample]\nframes = -4\n").unwrap();
        let err = expand(line(&["sample", "--rig", "builtin:ada"]), &real).unwrap_err().to_string();
        assert!(err.contains("`frames` = -4") && err.contains("invalid"), "{err}");
        // A flag that needs another is checked for its value alone: the other may come later.
        std::fs::write(&path, "[retarget]\nreenact = \"r.ckpt\"\n").unwrap();
        assert!(expand(line(&["retarget", "--bpnet", "b.ckpt"]), &real).is_ok());
        let _ = std::fs::remove_dir_all(dir);
    }
}
