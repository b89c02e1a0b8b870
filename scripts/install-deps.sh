#!/usr/bin/env bash
# Installs the Debian 12 packages darkhole's build, tests, examples and figures need (run as root).
set -euo pipefail
packages=(g++ cmake make pkg-config libeigen3-dev doctest-dev libcfitsio-dev libpng-dev libcli11-dev
          nlohmann-json3-dev libtomlplusplus-dev libbenchmark-dev liblbfgspp-dev libfftw3-dev libopenblas-openmp-dev liblapacke-dev gnuplot-nox fonts-dejavu-core
          pybind11-dev python3-dev python3-numpy python3-pytest python3-matplotlib python3-jsonschema python3-mypy python3-astropy python3-tqdm python3-nbclient python3-ipykernel python3-nbformat
          python3-pip python3-setuptools python3-venv doxygen python3-sphinx python3-breathe python3-myst-parser)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  echo "installing: ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}" > /dev/null
fi
