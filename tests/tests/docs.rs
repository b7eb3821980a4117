//! The documentation says what the code does: every relative link in README.md, ARCHITECTURE.md,
//! BENCHMARKS.md and docs/*.md resolves (to a file, and an `#anchor` to one of its headings),
//! docs/scenario.md lists exactly the scenario's keys with their flags, and every `supervisor`
//! command in a shell code block is one the supervisor's own command line accepts.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use clap::Parser as _;

/// The workspace's root.
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ is inside the workspace")
        .to_path_buf()
}

/// The markdown files whose links and commands are checked.
fn documents() -> Vec<PathBuf> {
    let root = root();
    let mut files: Vec<PathBuf> = ["README.md", "ARCHITECTURE.md", "BENCHMARKS.md"]
        .iter()
        .map(|f| root.join(f))
        .collect();
    let mut guides: Vec<PathBuf> = std::fs::read_dir(root.join("docs"))
        .expect("docs/ exists")
        .map(|e| e.expect("docs/ is readable").path())
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    guides.sort();
    files.extend(guides);
    for f in &files {
        assert!(f.is_file(), "{} is missing", f.display());
    }
    files
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()))
}

fn relative(path: &Path) -> String {
    path.strip_prefix(root())
        .unwrap_or(path)
        .display()
        .to_string()
}

/// A fenced code block: its info string (`sh`, `toml`, ...), the line of its first line
/// (1-based) and its lines.
struct CodeBlock {
    info: String,
    first_line: usize,
    lines: Vec<String>,
}

/// The text outside fenced code blocks (the blocks' lines left empty, so that line numbers
/// stay) and the blocks.
fn split_code(text: &str) -> (String, Vec<CodeBlock>) {
    let mut prose = String::new();
    let mut blocks = Vec::new();
    let mut open: Option<(String, CodeBlock)> = None;
    for (i, line) in text.lines().enumerate() {
        let trimmed = line.trim_start();
        let fence = ["```", "~~~"].into_iter().find(|f| trimmed.starts_with(f));
        match (&mut open, fence) {
            (None, Some(f)) => {
                let info = trimmed.trim_start_matches(f).trim().to_string();
                let block = CodeBlock {
                    info,
                    first_line: i + 2,
                    lines: Vec::new(),
                };
                open = Some((f.to_string(), block));
            }
            (Some((f, _)), Some(g))
                if *f == g && trimmed.trim_start_matches(g).trim().is_empty() =>
            {
                blocks.push(open.take().expect("a block is open").1);
            }
            (Some((_, block)), _) => block.lines.push(line.to_string()),
            (None, None) => prose.push_str(line),
        }
        prose.push('\n');
    }
    if let Some((_, block)) = open {
        blocks.push(block);
    }
    (prose, blocks)
}

/// `text` with inline code spans blanked out (a span does not cross a blank line).
fn without_code_spans(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for paragraph in text.split_inclusive("\n\n") {
        let mut in_code = false;
        for c in paragraph.chars() {
            if c == '`' {
                in_code = !in_code;
                out.push(' ');
            } else if in_code && c != '\n' {
                out.push(' ');
            } else {
                out.push(c);
            }
        }
    }
    out
}

/// The targets of the inline links and images of `prose`, with the line each is on.
fn link_targets(prose: &str) -> Vec<(usize, String)> {
    let text = without_code_spans(prose);
    let mut targets = Vec::new();
    let mut rest = text.as_str();
    let mut offset = 0;
    while let Some(at) = rest.find("](") {
        let start = at + 2;
        let Some(len) = rest[start..].find(')') else {
            break;
        };
        let target = rest[start..start + len].trim();
        // `[text](target "title")`
        let target = target.split_whitespace().next().unwrap_or("");
        let line = text[..offset + at].matches('\n').count() + 1;
        targets.push((line, target.to_string()));
        offset += start + len;
        rest = &rest[start + len..];
    }
    targets
}

/// GitHub's anchors of the headings of a markdown text: lower case, spaces to hyphens, every
/// other character but letters, digits, `-` and `_` dropped; a repeated one gets `-1`, `-2`.
fn anchors(text: &str) -> BTreeSet<String> {
    let (prose, _) = split_code(text);
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    let mut out = BTreeSet::new();
    for line in prose.lines() {
        let Some(heading) = line.strip_prefix('#') else {
            continue;
        };
        let heading = heading.trim_start_matches('#');
        if !heading.starts_with(' ') {
            continue;
        }
        let heading = heading.trim().trim_end_matches('#').trim();
        // A link in a heading keeps its text only.
        let mut plain = String::new();
        let mut rest = heading;
        while let Some(at) = rest.find("](") {
            plain.push_str(&rest[..at]);
            rest = rest[at..].split_once(')').map_or("", |(_, r)| r);
        }
        plain.push_str(rest);
        let slug: String = plain
            .to_lowercase()
            .chars()
            .filter_map(|c| match c {
                ' ' => Some('-'),
                c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
                _ => None,
            })
            .collect();
        let count = seen.entry(slug.clone()).or_insert(0);
        out.insert(if *count == 0 {
            slug.clone()
        } else {
            format!("{slug}-{count}")
        });
        *count += 1;
    }
    out
}

#[test]
fn every_relative_link_resolves() {
    let mut broken = Vec::new();
    let mut checked = 0;
    for doc in documents() {
        let (prose, _) = split_code(&read(&doc));
        for (line, target) in link_targets(&prose) {
            if target.is_empty() || target.contains("://") || target.starts_with("mailto:") {
                continue;
            }
            checked += 1;
            let (file, anchor) = match target.split_once('#') {
                Some((f, a)) => (f, Some(a)),
                None => (target.as_str(), None),
            };
            let path = if file.is_empty() {
                doc.clone()
            } else {
                doc.parent().expect("a document has a directory").join(file)
            };
            let at = format!("{}:{line}: `{target}`", relative(&doc));
            if !path.exists() {
                broken.push(format!("{at}: no such file {}", relative(&path)));
                continue;
            }
            if let Some(anchor) = anchor
                && path.extension().is_some_and(|e| e == "md")
                && !anchors(&read(&path)).contains(anchor)
            {
                broken.push(format!(
                    "{at}: {} has no heading `#{anchor}`",
                    relative(&path)
                ));
            }
        }
    }
    assert!(
        broken.is_empty(),
        "broken links ({} of {checked}):\n{}",
        broken.len(),
        broken.join("\n")
    );
    assert!(
        checked > 20,
        "only {checked} links found: is the parser right?"
    );
}

/// The keys of a scenario table as serde reads it: the field names its refusal of an unknown
/// key lists (every table of a scenario refuses unknown keys).
macro_rules! keys_of {
    ($table:literal, $ty:ty) => {
        keys_in_refusal(
            $table,
            serde_json::from_str::<$ty>(r#"{"zz_no_such_key": 0}"#).map(|_| ()),
        )
    };
}

fn keys_in_refusal(table: &str, parsed: Result<(), serde_json::Error>) -> Vec<String> {
    let err = match parsed {
        Ok(()) => panic!("{table} accepts an unknown key: its keys cannot be listed"),
        Err(e) => e.to_string(),
    };
    let expected = err
        .split_once("expected")
        .unwrap_or_else(|| panic!("{table}: not an unknown-field refusal: {err}"))
        .1;
    let keys: Vec<String> = expected
        .split('`')
        .skip(1)
        .step_by(2)
        .map(str::to_string)
        .collect();
    assert!(!keys.is_empty(), "{table}: no keys in {err}");
    keys
}

/// Every key of a scenario: `a` for a top-level key, `a.b` for key `b` of table `[a]` (or of
/// each `[[a]]`).
fn scenario_keys() -> BTreeSet<String> {
    let nested: [(&str, Vec<String>); 7] = [
        ("", keys_of!("the formation", formation::FormationSpec)),
        ("", keys_of!("the run", scenario::RunSpec)),
        ("reference.", keys_of!("[reference]", formation::Reference)),
        (
            "reference.segments.",
            keys_of!("[[reference.segments]]", formation::reference::Segment),
        ),
        ("hosts.", keys_of!("[[hosts]]", scenario::hosts::HostSpec)),
        ("tls.", keys_of!("[tls]", scenario::hosts::TlsSpec)),
        (
            "controller.",
            keys_of!("[controller]", scenario::ControllerSpec),
        ),
    ];
    let mut keys = BTreeSet::new();
    for (prefix, fields) in &nested {
        if let Some(table) = prefix.strip_suffix('.') {
            assert!(
                keys.contains(table),
                "`{table}` is no longer a key of its parent: update this test's tables"
            );
        }
        for f in fields {
            assert!(keys.insert(format!("{prefix}{f}")), "`{prefix}{f}` twice");
        }
    }
    keys
}

/// The flag of each scenario key that has one (`--n` for `n`, `--controller` for
/// `controller.path`), from the scenario's own clap definition.
fn scenario_flags(keys: &BTreeSet<String>) -> BTreeMap<String, String> {
    use clap::Args as _;
    let cmd = scenario::Scenario::augment_args(clap::Command::new("scenario"));
    let mut flags = BTreeMap::new();
    for arg in cmd.get_arguments() {
        let id = arg.get_id().as_str();
        // A table's field is `TABLE.FIELD`; its flag's id is the field's name, or
        // `TABLE_FIELD` where the bare name would be ambiguous (`tls_ca` for `tls.ca`).
        let tabled = id
            .split_once('_')
            .map(|(table, field)| format!("{table}.{field}"));
        let key = [
            Some(id.to_string()),
            Some(format!("controller.{id}")),
            tabled,
        ]
        .into_iter()
        .flatten()
        .find(|k| keys.contains(k))
        .unwrap_or_else(|| panic!("the flag of `{id}` is no scenario key"));
        let long = arg
            .get_long()
            .unwrap_or_else(|| panic!("`{id}` has a flag without a long name"));
        flags.insert(key, format!("--{long}"));
    }
    flags
}

/// The cells of a markdown table row (`\|` is a pipe inside a cell).
fn cells(row: &str) -> Vec<String> {
    let inner = row.trim().trim_start_matches('|').trim_end_matches('|');
    let mut out = vec![String::new()];
    let mut chars = inner.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '\\' if chars.peek() == Some(&'|') => {
                out.last_mut().expect("a cell").push('|');
                chars.next();
            }
            '|' => out.push(String::new()),
            c => out.last_mut().expect("a cell").push(c),
        }
    }
    out.into_iter().map(|c| c.trim().to_string()).collect()
}

/// The rows of docs/scenario.md's key tables (those whose header starts `| key | flag |`):
/// key, flag cell and line.
fn documented_keys() -> Vec<(String, String, usize)> {
    let path = root().join("docs/scenario.md");
    let (prose, _) = split_code(&read(&path));
    let mut rows = Vec::new();
    let mut in_table = false;
    for (i, line) in prose.lines().enumerate() {
        let line = line.trim();
        if !line.starts_with('|') {
            in_table = false;
            continue;
        }
        let cells = cells(line);
        if cells.len() >= 2 && cells[0] == "key" && cells[1] == "flag" {
            in_table = true;
            continue;
        }
        if !in_table || cells[0].chars().all(|c| c == '-' || c == ':') {
            continue;
        }
        let key = cells[0]
            .strip_prefix('`')
            .and_then(|k| k.strip_suffix('`'))
            .unwrap_or_else(|| {
                panic!(
                    "docs/scenario.md:{}: the key `{}` is not in backticks",
                    i + 1,
                    cells[0]
                )
            });
        rows.push((key.to_string(), cells[1].clone(), i + 1));
    }
    rows
}

#[test]
fn scenario_md_lists_every_scenario_key_and_no_other() {
    let keys = scenario_keys();
    let flags = scenario_flags(&keys);
    let rows = documented_keys();
    let mut problems = Vec::new();
    let mut documented = BTreeSet::new();
    for (key, flag_cell, line) in &rows {
        let at = format!("docs/scenario.md:{line}: `{key}`");
        if !documented.insert(key.clone()) {
            problems.push(format!("{at}: listed twice"));
        }
        if !keys.contains(key) {
            problems.push(format!("{at}: no such scenario key"));
            continue;
        }
        let written = flag_cell.split('`').nth(1).filter(|f| f.starts_with("--"));
        match (flags.get(key), written) {
            (Some(flag), Some(w)) if w == flag => {}
            (Some(flag), _) => {
                problems.push(format!("{at}: its flag is `{flag}`, not {flag_cell}"))
            }
            (None, Some(w)) => problems.push(format!("{at}: has no flag, not `{w}`")),
            (None, None) => {}
        }
    }
    for key in keys.difference(&documented) {
        let flag = flags
            .get(key)
            .map_or("no flag".to_string(), |f| format!("flag `{f}`"));
        problems.push(format!(
            "docs/scenario.md: the key `{key}` ({flag}) is missing"
        ));
    }
    assert!(
        problems.is_empty(),
        "docs/scenario.md and the scenario's types disagree:\n{}",
        problems.join("\n")
    );
}

/// The words of a shell command line, with `'...'` and `"..."` quoting, `\` escapes and `#`
/// comments; a control operator (`&&`, `|`, `;`, `&`) is a word of its own.
fn shell_words(line: &str) -> Vec<String> {
    let mut words = Vec::new();
    let mut word: Option<String> = None;
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '\'' => {
                let w = word.get_or_insert_with(String::new);
                for c in chars.by_ref() {
                    if c == '\'' {
                        break;
                    }
                    w.push(c);
                }
            }
            '"' => {
                let w = word.get_or_insert_with(String::new);
                while let Some(c) = chars.next() {
                    match c {
                        '"' => break,
                        '\\' => w.extend(chars.next()),
                        c => w.push(c),
                    }
                }
            }
            '\\' => word.get_or_insert_with(String::new).extend(chars.next()),
            '#' if word.is_none() => break,
            c if c.is_whitespace() => words.extend(word.take()),
            '&' | '|' | ';' => {
                words.extend(word.take());
                let mut op = c.to_string();
                if chars.peek() == Some(&c) {
                    op.push(c);
                    chars.next();
                }
                words.push(op);
            }
            c => word.get_or_insert_with(String::new).push(c),
        }
    }
    words.extend(word);
    words
}

/// The arguments after the program of a simple command that runs the workspace's executable
/// `program` (of package `package`): `program ...`, `target/release/program ...` or `cargo run
/// ... -p package [--bin program] -- ...`.
fn program_args(words: &[String], package: &str, program: &str) -> Option<Vec<String>> {
    let words: Vec<&String> = words
        .iter()
        .skip_while(|w| w.contains('=') && !w.starts_with('-'))
        .collect();
    let first = words.first()?;
    let args: Vec<&String> = if *first == program || first.ends_with(&format!("/{program}")) {
        words[1..].to_vec()
    } else if *first == "cargo" && words.get(1).is_some_and(|w| *w == "run") {
        let dashes = words.iter().position(|w| *w == "--").unwrap_or(words.len());
        let given = |flags: &[&str]| {
            words[..dashes]
                .windows(2)
                .find(|w| flags.contains(&w[0].as_str()))
                .map(|w| w[1].as_str())
        };
        let bin = given(&["--bin"]);
        let runs_it = match given(&["-p", "--package"]) {
            Some(p) => p == package && bin.unwrap_or(package) == program,
            None => bin == Some(program),
        };
        if !runs_it {
            return None;
        }
        words.get(dashes + 1..).unwrap_or_default().to_vec()
    } else {
        return None;
    };
    // Redirections end the arguments.
    let args = args
        .into_iter()
        .take_while(|w| !w.starts_with('>') && !w.starts_with('<') && !w.starts_with("2>"))
        .cloned()
        .collect();
    Some(args)
}

fn supervisor_args(words: &[String]) -> Option<Vec<String>> {
    program_args(words, "supervisor", "supervisor")
}

/// The simple commands of the shell code blocks (`sh`, `bash`, `shell`, `console`) of `doc`,
/// each with the line it starts on: lines continued with a trailing `\` make one, and `&&`,
/// `||`, `|`, `;` and `&` separate them.
fn shell_commands(doc: &Path) -> Vec<(usize, Vec<String>)> {
    let (_, blocks) = split_code(&read(doc));
    let mut commands = Vec::new();
    for block in blocks {
        let console = block.info == "console";
        if !["sh", "bash", "shell", "console"].contains(&block.info.as_str()) {
            continue;
        }
        let mut logical: Vec<(usize, String)> = Vec::new();
        let mut continued = false;
        for (i, line) in block.lines.iter().enumerate() {
            let mut line = line.as_str();
            if console && !continued {
                match line.strip_prefix("$ ") {
                    Some(command) => line = command,
                    None => continue,
                }
            }
            let (text, goes_on) = match line.trim_end().strip_suffix('\\') {
                Some(t) => (t, true),
                None => (line, false),
            };
            if continued {
                let last = logical.last_mut().expect("a line to continue");
                last.1.push(' ');
                last.1.push_str(text);
            } else {
                logical.push((block.first_line + i, text.to_string()));
            }
            continued = goes_on;
        }
        for (line, text) in logical {
            let words = shell_words(&text);
            for command in words.split(|w| ["&&", "||", "|", ";", "&"].contains(&w.as_str())) {
                if !command.is_empty() {
                    commands.push((line, command.to_vec()));
                }
            }
        }
    }
    commands
}

#[test]
fn every_supervisor_command_in_the_docs_is_accepted() {
    let mut refused = Vec::new();
    let mut checked = 0;
    for doc in documents() {
        for (line, command) in shell_commands(&doc) {
            let Some(args) = supervisor_args(&command) else {
                continue;
            };
            checked += 1;
            let argv = std::iter::once("supervisor".to_string()).chain(args.clone());
            if let Err(e) = supervisor::Cli::try_parse_from(argv)
                && !matches!(
                    e.kind(),
                    clap::error::ErrorKind::DisplayHelp | clap::error::ErrorKind::DisplayVersion
                )
            {
                let why = e.to_string();
                let why = why.lines().next().unwrap_or_default();
                refused.push(format!(
                    "{}:{line}: supervisor {}\n    {why}",
                    relative(&doc),
                    args.join(" ")
                ));
            }
        }
    }
    assert!(
        refused.is_empty(),
        "commands the supervisor refuses ({} of {checked}):\n{}",
        refused.len(),
        refused.join("\n")
    );
    assert!(
        checked > 20,
        "only {checked} supervisor commands found: is the parser right?"
    );
}

/// The bench's commands in the README and the guides (BENCHMARKS.md's history keeps the
/// commands of the builds it measured), run with `--help` appended: clap refuses an unknown
/// subcommand, flag or value before it prints the help. The bench's executables are the ones
/// `cargo test --workspace` built; a test run without them fails, naming the command that
/// builds them.
#[test]
fn every_bench_command_in_the_guides_is_accepted() {
    let root = root();
    let mut docs = vec![root.join("README.md")];
    docs.extend(
        documents()
            .into_iter()
            .filter(|d| d.starts_with(root.join("docs"))),
    );
    let exe_dir = std::env::current_exe()
        .expect("the test knows its own executable")
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>/deps/ has a parent")
        .to_path_buf();
    let mut refused = Vec::new();
    let mut checked = 0;
    for doc in &docs {
        for (line, command) in shell_commands(doc) {
            for program in ["bench", "chaos-soak"] {
                let Some(args) = program_args(&command, "bench", program) else {
                    continue;
                };
                let exe = exe_dir.join(program);
                assert!(
                    exe.is_file(),
                    "{} is not built, so `{program} {}` cannot be checked: `cargo test \
                     --workspace` builds it, or `cargo build --release -p bench`",
                    exe.display(),
                    args.join(" ")
                );
                checked += 1;
                let out = std::process::Command::new(&exe)
                    .args(&args)
                    .arg("--help")
                    .output()
                    .unwrap_or_else(|e| panic!("cannot run {}: {e}", exe.display()));
                if !out.status.success() {
                    let stderr = String::from_utf8_lossy(&out.stderr);
                    refused.push(format!(
                        "{}:{line}: {program} {}\n    {}",
                        relative(doc),
                        args.join(" "),
                        stderr.lines().next().unwrap_or_default()
                    ));
                }
            }
        }
    }
    assert!(
        refused.is_empty(),
        "commands the bench refuses ({} of {checked}):\n{}",
        refused.len(),
        refused.join("\n")
    );
}

#[test]
fn the_readme_begins_with_the_commands_ci_runs() {
    let (_, blocks) = split_code(&read(&root().join("README.md")));
    let first: Vec<String> = blocks
        .first()
        .expect("the README has a code block")
        .lines
        .iter()
        .map(|l| {
            l.split(" #")
                .next()
                .unwrap_or_default()
                .trim_end()
                .to_string()
        })
        .filter(|l| !l.trim().is_empty())
        .take(2)
        .collect();
    assert_eq!(
        first,
        [
            "cargo run --release -p supervisor -- run",
            "cargo test --release --workspace"
        ],
        "the README's first two commands are the ones .ci/run runs"
    );
}

#[test]
fn the_parsers_of_this_test_read_what_they_should() {
    assert_eq!(
        shell_words(r#"supervisor run --n 8 --plot "a b.png" && echo x # comment"#),
        [
            "supervisor",
            "run",
            "--n",
            "8",
            "--plot",
            "a b.png",
            "&&",
            "echo",
            "x"
        ]
    );
    let words = shell_words("cargo run --release -p supervisor -- run --n 8 > out.json");
    assert_eq!(
        supervisor_args(&words).expect("a supervisor command"),
        ["run", "--n", "8"]
    );
    assert_eq!(
        supervisor_args(&shell_words("cargo install --path supervisor")),
        None
    );
    let slugs = anchors(
        "# A title\n## Live view\n```sh\n# not a heading\n```\n## `--spares`, the pool\n## Live view\n",
    );
    assert_eq!(
        slugs,
        ["a-title", "live-view", "live-view-1", "--spares-the-pool"]
            .map(String::from)
            .into_iter()
            .collect()
    );
    assert_eq!(
        cells("| `max_speed` | `\\|u_i\\|` |"),
        ["`max_speed`", "`|u_i|`"]
    );
}
