//! Records the git commit the launcher is built from (`NAVBOX_GIT_COMMIT`, "unknown"
//! outside a git checkout), for the provenance of `navbox paper`'s outputs. The script
//! reruns when HEAD or the branch it points to moves (not on every edit: the commit, not
//! the working tree's state, is what it records).

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let o = Command::new("git").args(args).output().ok()?;
    o.status
        .success()
        .then(|| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .filter(|s| !s.is_empty())
}

fn main() {
    let commit = git(&["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".to_string());
    println!("cargo:rustc-env=NAVBOX_GIT_COMMIT={commit}");
    println!("cargo:rerun-if-changed=build.rs");
    let mut watch = vec!["HEAD".to_string(), "packed-refs".to_string()];
    if let Some(r) = git(&["symbolic-ref", "-q", "HEAD"]) {
        watch.push(r);
    }
    for w in watch {
        // Only existing files: a missing one would make cargo rerun this on every build.
        if let Some(p) = git(&["rev-parse", "--git-path", &w])
            && std::path::Path::new(&p).is_file()
        {
            println!("cargo:rerun-if-changed={p}");
        }
    }
}
