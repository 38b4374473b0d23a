# Wheels for every platform users have, an sdist, a smoke test of each in a fresh environment,
# and publishing to PyPI on a version tag through trusted publishing (no API token).
# Every wheel is abi3 (one wheel per platform serves CPython >= 3.10). docs/release.md says
# how to cut a release; .ci/run builds and smoke-tests the manylinux_2_28 x86_64 wheel locally.
name: release

on:
  push:
    tags: ["v*"]
  pull_request:
    paths: [".github/workflows/release.yml", "pyproject.toml", "Cargo.toml", "Cargo.lock", "rust/**"]
  workflow_dispatch:

permissions:
  contents: read

jobs:
  wheel:
    name: wheel ${{ matrix.name }}
    runs-on: ${{ matrix.runner }}
    strategy:
      fail-fast: false
      matrix:
        include:
          # torch >= 2.6 has wheels for the first four; on musllinux and Intel macOS only
          # d4rt.geometry can run, so their smoke test installs the wheel without torch.
          - {name: manylinux_2_28 x86_64, runner: ubuntu-24.04, target: x86_64, manylinux: "2_28", smoke: full}
          - {name: manylinux_2_28 aarch64, runner: ubuntu-24.04-arm, target: aarch64, manylinux: "2_28", smoke: full}
          - {name: macOS arm64, runner: macos-15, target: aarch64, manylinux: "", smoke: full}
          - {name: Windows x86_64, runner: windows-2025, target: x64, manylinux: "", smoke: full}
          - {name: musllinux_1_2 x86_64, runner: ubuntu-24.04, target: x86_64, manylinux: musllinux_1_2, smoke: musl}
          - {name: macOS x86_64, runner: macos-15-intel, target: x86_64, manylinux: "", smoke: geometry}
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.12"
      - uses: PyO3/maturin-action@v1
        with:
          target: ${{ matrix.target }}
          manylinux: ${{ matrix.manylinux || 'auto' }}
          args: --release --out dist
      - name: smoke test (fresh venv, no Rust toolchain on PATH)
        if: matrix.smoke != 'musl'
        shell: bash
        run: python .ci/smoke_wheel.py dist/*.whl ${{ matrix.smoke == 'geometry' && '--geometry-only' || '' }}
      - name: smoke test (Alpine container)
        if: matrix.smoke == 'musl'
        run: >-
          docker run --rm -v "$PWD:/io" -w /io python:3.12-alpine
          python .ci/smoke_wheel.py dist/*.whl --geometry-only
      - uses: actions/upload-artifact@v4
        with:
          name: wheel-${{ matrix.runner }}-${{ matrix.target }}-${{ matrix.manylinux || 'native' }}
          path: dist/*.whl

  sdist:
    runs-on: ubuntu-24.04
    steps:
      - uses: actions/checkout@v4
      - uses: PyO3/maturin-action@v1
        with:
          command: sdist
          args: --out dist
      - name: the sdist builds and installs (needs a Rust toolchain, as any source build)
        run: |
          python -m venv /tmp/from-sdist
          /tmp/from-sdist/bin/pip install dist/*.tar.gz
          cd /tmp && /tmp/from-sdist/bin/python -c "import d4rt.geometry, d4rt; print(d4rt.__file__)"
      - uses: actions/upload-artifact@v4
        with:
          name: sdist
          path: dist/*.tar.gz

  publish:
    # On a version tag only, after every wheel and the sdist passed. PyPI must list this
    # repository and workflow (release.yml, environment "pypi") as a trusted publisher.
    if: startsWith(github.ref, 'refs/tags/v')
    needs: [wheel, sdist]
    runs-on: ubuntu-24.04
    environment: pypi
    permissions:
      id-token: write
    steps:
      - uses: actions/download-artifact@v4
        with:
          path: dist
          merge-multiple: true
      - uses: pypa/gh-action-pypi-publish@release/v1
