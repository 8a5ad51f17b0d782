# The same checks as the project's own CI: formatting, clippy and the test suite
# (.ci/run). The process tests start their own redis-server and prometheus servers, so
# both are installed first (with sudo); .ci/run then skips its own apt-get.
name: ci

on:
  push:
  pull_request:
  workflow_dispatch:

concurrency:
  group: ci-${{ github.ref }}
  cancel-in-progress: true

permissions:
  contents: read

jobs:
  test:
    runs-on: ubuntu-latest
    timeout-minutes: 90
    steps:
      - uses: actions/checkout@v4

      - name: Install Rust 1.95
        uses: dtolnay/rust-toolchain@master
        with:
          toolchain: "1.95"
          components: rustfmt, clippy

      - uses: Swatinem/rust-cache@v2

      - name: Install redis-server and prometheus
        run: |
          sudo apt-get update -qq
          sudo apt-get install -y -qq redis-server prometheus
          # The packages start system services; the tests start their own on free ports.
          sudo systemctl stop redis-server prometheus || true

      - name: .ci/run
        run: bash .ci/run
        env:
          CI: "true"
