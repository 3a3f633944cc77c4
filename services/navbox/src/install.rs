//! `navbox install`: lay out a deployment of the three processes under systemd.
//!
//! Under `--prefix P` (staged under `--destdir D` when given, DESTDIR-style: files go to
//! `D/P/...` while every path written into them names `P/...`):
//!
//! | what | where |
//! |---|---|
//! | `navbox`, `imu-frontend`, `gnss-receiver`, `nav-computer` | `P/bin/` |
//! | `navbox.target`, `navbox-epoch.service`, `navbox-<process>.service` | `P/lib/systemd/system/` |
//! | the `navbox` system user (`systemd-sysusers`) | `P/lib/sysusers.d/navbox.conf` |
//! | the per-process configurations, the scenario they came from | `C/<process>.json`, `C/scenario.toml` |
//! | the README (with `docs/*.md`) and the deployment notes the units point to | `P/share/doc/navbox/` |
//!
//! `C` (`--confdir`) is `/etc/navbox` for the prefixes `/usr` and `/usr/local`, else
//! `P/etc/navbox`. The unit files are the templates in `deploy/systemd/` (compiled in) with
//! `@BINDIR@`, `@CONFDIR@`, `@DOCDIR@` and `@CPUS@` filled in. The configurations are those
//! `navbox run` would write for the scenario, in real time, with the deployment's fixed
//! places: iceoryx2 domain `navbox` rooted in `/run/navbox/iox2` (outside `/tmp`), outputs
//! in `/var/lib/navbox` (the units' `StateDirectory=`). No root is needed for a prefix the
//! user can write; nothing outside it is touched (no `systemctl`, no user creation).

use anyhow::{Context, bail};
use navbox_common::fsutil::write_atomic;
use navbox_common::time::Mode;
use navbox_system::say;
use navbox_system::scenario::Scenario;
use navbox_system::system::SystemConfig;
use std::path::{Path, PathBuf};

/// The iceoryx2 domain of a deployment (one system per machine).
pub const DEPLOY_DOMAIN: &str = "navbox";
/// Where a deployment's iceoryx2 root directories live: the units' `RuntimeDirectory=`.
pub const DEPLOY_IPC_ROOT: &str = "/run/navbox/iox2";
/// A deployment's run directory: the units' `StateDirectory=`.
pub const DEPLOY_OUT_DIR: &str = "/var/lib/navbox";
/// The epoch file `navbox-epoch.service` writes and the processes read.
pub const DEPLOY_EPOCH_FILE: &str = "/run/navbox/epoch";

/// The unit templates, by installed file name.
pub const UNITS: [(&str, &str); 5] = [
    (
        "navbox.target",
        include_str!("../../../deploy/systemd/navbox.target"),
    ),
    (
        "navbox-epoch.service",
        include_str!("../../../deploy/systemd/navbox-epoch.service"),
    ),
    (
        "navbox-nav-computer.service",
        include_str!("../../../deploy/systemd/navbox-nav-computer.service"),
    ),
    (
        "navbox-gnss-receiver.service",
        include_str!("../../../deploy/systemd/navbox-gnss-receiver.service"),
    ),
    (
        "navbox-imu-frontend.service",
        include_str!("../../../deploy/systemd/navbox-imu-frontend.service"),
    ),
];
const SYSUSERS: &str = include_str!("../../../deploy/sysusers.d/navbox.conf");
const README: &str = include_str!("../../../README.md");
const DEPLOY_README: &str = include_str!("../../../deploy/README.md");
/// The documents the README links to (`docs/*.md`), installed beside it so its links resolve
/// (`P/share/doc/navbox/docs/`; the figures' SVG and HTML reports are not installed).
const DOCS: [(&str, &str); 10] = [
    ("README.md", include_str!("../../../docs/README.md")),
    (
        "architecture.md",
        include_str!("../../../docs/architecture.md"),
    ),
    (
        "dependencies.md",
        include_str!("../../../docs/dependencies.md"),
    ),
    ("figures.md", include_str!("../../../docs/figures.md")),
    ("glossary.md", include_str!("../../../docs/glossary.md")),
    ("models.md", include_str!("../../../docs/models.md")),
    ("operations.md", include_str!("../../../docs/operations.md")),
    ("outputs.md", include_str!("../../../docs/outputs.md")),
    ("own-data.md", include_str!("../../../docs/own-data.md")),
    ("scenarios.md", include_str!("../../../docs/scenarios.md")),
];

/// The four binaries, copied from beside the running `navbox`.
pub const BINARIES: [&str; 4] = ["navbox", "imu-frontend", "gnss-receiver", "nav-computer"];

/// What to install.
#[derive(Debug, Clone)]
pub struct InstallRequest {
    pub prefix: PathBuf,
    pub destdir: Option<PathBuf>,
    pub confdir: Option<PathBuf>,
    /// `CPUAffinity=` of the three processes (a systemd CPU list: `1`, `2-3`).
    pub cpus: String,
    pub scenario: Scenario,
    /// Where the binaries are (the running launcher's directory).
    pub bin_dir: PathBuf,
}

/// What was installed, final paths (as the system will see them).
#[derive(Debug, Clone)]
pub struct Installed {
    pub bindir: PathBuf,
    pub unitdir: PathBuf,
    pub confdir: PathBuf,
    /// Every file written, staged paths (under `destdir`).
    pub files: Vec<PathBuf>,
}

impl InstallRequest {
    fn confdir(&self) -> PathBuf {
        match &self.confdir {
            Some(c) => c.clone(),
            None if self.prefix == Path::new("/usr") || self.prefix == Path::new("/usr/local") => {
                PathBuf::from("/etc/navbox")
            }
            None => self.prefix.join("etc/navbox"),
        }
    }
    /// `path` (final) as staged under `destdir`.
    fn staged(&self, path: &Path) -> PathBuf {
        match &self.destdir {
            Some(d) => d.join(path.strip_prefix("/").unwrap_or(path)),
            None => path.to_path_buf(),
        }
    }
}

/// A unit template with its placeholders filled in; an unknown placeholder is an error (a
/// template that drifted from this code).
pub fn render_unit(
    template: &str,
    bindir: &Path,
    confdir: &Path,
    docdir: &Path,
    cpus: &str,
) -> anyhow::Result<String> {
    let text = template
        .replace("@BINDIR@", &bindir.display().to_string())
        .replace("@CONFDIR@", &confdir.display().to_string())
        .replace("@DOCDIR@", &docdir.display().to_string())
        .replace("@CPUS@", cpus);
    if let Some(at) = text.find('@')
        && text[at + 1..].find('@').is_some_and(|n| {
            text[at + 1..at + 1 + n]
                .bytes()
                .all(|b| b.is_ascii_uppercase())
        })
    {
        bail!(
            "unit template has an unknown placeholder near `{}`",
            &text[at..]
        );
    }
    Ok(text)
}

fn write_file(
    path: &Path,
    bytes: &[u8],
    mode: u32,
    files: &mut Vec<PathBuf>,
) -> anyhow::Result<()> {
    use std::os::unix::fs::PermissionsExt;
    write_atomic(path, bytes)?;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode))
        .with_context(|| format!("{}: setting its mode", path.display()))?;
    files.push(path.to_path_buf());
    Ok(())
}

/// Install (see the module docs).
pub fn install(req: &InstallRequest) -> anyhow::Result<Installed> {
    if !req.prefix.is_absolute() {
        bail!(
            "--prefix {}: give an absolute path (the units name it)",
            req.prefix.display()
        );
    }
    if req.scenario.mode != Mode::Realtime {
        bail!(
            "the scenario runs in lockstep: a deployment runs in real time (add --mode realtime); \
             lockstep is the launcher's deterministic replay"
        );
    }
    let cpus_ok = !req.cpus.is_empty()
        && req
            .cpus
            .bytes()
            .all(|b| b.is_ascii_digit() || b == b'-' || b == b',' || b == b' ');
    if !cpus_ok {
        bail!(
            "--cpus {:?}: a CPU list such as `1`, `2-3` or `1,3`",
            req.cpus
        );
    }
    let bindir = req.prefix.join("bin");
    let unitdir = req.prefix.join("lib/systemd/system");
    let sysusersdir = req.prefix.join("lib/sysusers.d");
    let docdir = req.prefix.join("share/doc/navbox");
    let confdir = req.confdir();
    if !confdir.is_absolute() {
        bail!("--confdir {}: give an absolute path", confdir.display());
    }
    let mut files = Vec::new();
    for b in BINARIES {
        let src = req.bin_dir.join(b);
        let bytes = std::fs::read(&src).with_context(|| {
            format!(
                "{}: the binaries are installed from beside navbox (build them: cargo build \
                 --release --workspace)",
                src.display()
            )
        })?;
        write_file(&req.staged(&bindir.join(b)), &bytes, 0o755, &mut files)?;
    }
    for (name, template) in UNITS {
        let text = render_unit(template, &bindir, &confdir, &docdir, &req.cpus)
            .with_context(|| format!("unit {name}"))?;
        write_file(
            &req.staged(&unitdir.join(name)),
            text.as_bytes(),
            0o644,
            &mut files,
        )?;
    }
    write_file(
        &req.staged(&sysusersdir.join("navbox.conf")),
        SYSUSERS.as_bytes(),
        0o644,
        &mut files,
    )?;
    write_file(
        &req.staged(&docdir.join("README.md")),
        README.as_bytes(),
        0o644,
        &mut files,
    )?;
    for (name, text) in DOCS {
        write_file(
            &req.staged(&docdir.join("docs").join(name)),
            text.as_bytes(),
            0o644,
            &mut files,
        )?;
    }
    write_file(
        &req.staged(&docdir.join("deploy.md")),
        DEPLOY_README.as_bytes(),
        0o644,
        &mut files,
    )?;
    let mut sys =
        SystemConfig::from_scenario(&req.scenario, DEPLOY_DOMAIN, Path::new(DEPLOY_OUT_DIR))?;
    sys.run.ipc_root = Some(PathBuf::from(DEPLOY_IPC_ROOT));
    let staged_conf = req.staged(&confdir);
    sys.write_process_configs(&staged_conf)?;
    for p in navbox_system::system::MEMBERS {
        let f = staged_conf.join(format!("{}.json", p.process_name()));
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&f, std::fs::Permissions::from_mode(0o644))?;
        files.push(f);
    }
    write_file(
        &staged_conf.join("scenario.toml"),
        toml::to_string(&req.scenario)?.as_bytes(),
        0o644,
        &mut files,
    )?;
    Ok(Installed {
        bindir,
        unitdir,
        confdir,
        files,
    })
}

/// `navbox install`: [`install`], then the files written and what to run next printed.
pub fn command(req: &InstallRequest) -> anyhow::Result<()> {
    use anyhow::Context as _;
    let done = install(req).context("navbox install")?;
    for f in &done.files {
        say!("  {}", f.display());
    }
    say!(
        "installed: binaries in {}, units in {}, configurations in {}",
        done.bindir.display(),
        done.unitdir.display(),
        done.confdir.display()
    );
    say!(
        "then (as root): systemd-sysusers && systemctl daemon-reload && \
         systemctl enable --now navbox.target"
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_template_renders_without_a_placeholder_left() {
        for (name, t) in UNITS {
            let text = render_unit(
                t,
                Path::new("/opt/nb/bin"),
                Path::new("/etc/navbox"),
                Path::new("/opt/nb/share/doc/navbox"),
                "1",
            )
            .unwrap();
            assert!(!text.contains('@'), "{name}: {text}");
        }
        assert!(
            render_unit(
                "x=@NOPE@",
                Path::new("/"),
                Path::new("/"),
                Path::new("/"),
                "1"
            )
            .is_err()
        );
    }

    #[test]
    fn the_process_units_carry_the_settings_the_deployment_needs() {
        for (name, t) in UNITS
            .iter()
            .filter(|(n, _)| n.starts_with("navbox-") && !n.contains("epoch"))
        {
            for key in [
                "Type=notify",
                "Restart=on-failure",
                "RemoveIPC=no",
                "PrivateTmp=no",
                "WatchdogSec=",
                "CPUAffinity=",
                "CPUSchedulingPolicy=fifo",
                "LimitMEMLOCK=infinity",
                "--epoch-file /run/navbox/epoch",
                "PartOf=navbox.target",
                "SuccessExitStatus=143",
            ] {
                assert!(t.contains(key), "{name} lacks {key}");
            }
        }
    }
}
