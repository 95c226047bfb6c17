# Source this before cargo in a development checkout: `source scripts/dev-env.sh`.
# It sets clippy-driver as the workspace's rustc wrapper with -D warnings, as .ci/run does,
# so `cargo test --workspace --no-run` both lints and builds, and the test build's artifacts
# are the ones CI's lint stage reuses (switching the wrapper on and off rebuilds our crates).
RUSTC_WORKSPACE_WRAPPER="$(rustup which clippy-driver 2>/dev/null || command -v clippy-driver || true)"
export RUSTC_WORKSPACE_WRAPPER
export CLIPPY_ARGS="-D__CLIPPY_HACKERY__warnings__CLIPPY_HACKERY__"
