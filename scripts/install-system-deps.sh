#!/usr/bin/env bash
# Debian packages the pipeline needs: EGL/Mesa for MuJoCo's offscreen renderer (MUJOCO_GL=egl);
# headless Chromium and its chromedriver for the Competency UI's browser test and screenshot
# (tests/integration/test_ui_browser.py, scripts/screenshot_ui.py), with fonts to render text
# (chromium only recommends them, and recommends are not installed here).
set -euo pipefail
pkgs=(libegl1 libegl-mesa0 libgl1-mesa-dri libgles2
      chromium chromium-driver fonts-dejavu-core fonts-liberation)
missing=()
for p in "${pkgs[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
[ ${#missing[@]} -eq 0 ] && exit 0
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
