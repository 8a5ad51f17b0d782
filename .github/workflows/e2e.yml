# End-to-end test on a kind cluster: builds the three images, installs the chart, renders
# examples/renderjob.yaml and compares the result with a local render (e2e/run.sh).
name: e2e

on:
  push:
  pull_request:
  workflow_dispatch:

concurrency:
  group: e2e-${{ github.ref }}
  cancel-in-progress: true

permissions:
  contents: read

jobs:
  kind:
    runs-on: ubuntu-latest
    timeout-minutes: 90
    steps:
      - uses: actions/checkout@v4

      - name: Install Rust 1.95
        uses: dtolnay/rust-toolchain@master
        with:
          toolchain: "1.95"

      # Caches the local (embedded) render's release build; the images use BuildKit's
      # own cache mounts.
      - uses: Swatinem/rust-cache@v2

      - name: Install kind
        uses: helm/kind-action@v1
        with:
          version: v0.27.0
          install_only: true

      - name: Install kubectl
        uses: azure/setup-kubectl@v4
        with:
          version: v1.32.0

      - name: Install helm
        uses: azure/setup-helm@v4
        with:
          version: v3.16.2

      - name: Run e2e/run.sh
        run: bash e2e/run.sh

      - name: Upload e2e/out
        if: failure()
        uses: actions/upload-artifact@v4
        with:
          name: e2e-out
          path: e2e/out
          if-no-files-found: ignore
