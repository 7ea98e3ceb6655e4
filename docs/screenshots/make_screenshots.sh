#!/usr/bin/env bash
# Remake the screenshots of docs/screenshots/ (issue 19): a 12-camera session's calibration
# recording in the rerun viewer, and one coverage image. Not run by CI or the tests.
#
#   docs/screenshots/make_screenshots.sh [WORK_DIR]     (default /tmp/wandcal-shots)
#
# Needs a machine without a screen to have a virtual one: Xvfb, and Mesa's software Vulkan
# (lavapipe) for the viewer; installed with apt-get when missing (Debian/Ubuntu, as root).
# The viewer draws with Vulkan on llvmpipe (WGPU_BACKEND=vulkan; its GL backend refuses llvmpipe:
# "Adapter does not support drawing to texture format R32Float") and saves its own window with
# --screenshot-to (an X screenshot of the window, `import -window root`, came out black).
# WANDCAL and RERUN name the executables (default: those on PATH).
set -euo pipefail

here=$(cd "$(dirname "$0")" && pwd)
work=${1:-/tmp/wandcal-shots}
wandcal=${WANDCAL:-wandcal}
rerun=${RERUN:-rerun}
python=${PYTHON:-python}
shot_camera=${SHOT_CAMERA:-cam10}
mkdir -p "$work"

need=()
command -v Xvfb >/dev/null || need+=(xvfb)
command -v convert >/dev/null || need+=(imagemagick)
[ -e /usr/share/vulkan/icd.d/lvp_icd.x86_64.json ] || need+=(mesa-vulkan-drivers)
if [ ${#need[@]} -gt 0 ]; then
    apt-get update && apt-get install -y "${need[@]}"
fi

# 1. The session (12 cameras, 300 frames: a short session, so every camera's coverage has gaps)
#    and its calibration with the recording (--rerun: OUT/recording.rrd, OUT/coverage_<camera>.png).
[ -d "$work/s12/cam0" ] || "$wandcal" render studio12 -o "$work/s12" --seed 0 --frames 300
[ -f "$work/out/recording.rrd" ] || "$wandcal" calibrate "$work/s12" -o "$work/out" --wand 70,140 --rerun --jobs 2

# 2. Blueprints: the default layout, the 3-D view alone, the view graph alone; time at the last frame.
"$python" "$here/blueprints.py" "$work/out/rig.json" "$work/bp" "$shot_camera"

# 3. A virtual screen twice as wide as the viewer's window (drawn at 2 pixels per point, at the
#    top left), so that the pointer, which stays at the screen's centre (xdotool could not move
#    it on Xvfb), is outside the window: over a view, the pointer's 3-D position is marked
#    "Depth: ..." in every camera's view, and over an image a tooltip opens.
display=:${SHOT_DISPLAY:-97}
Xvfb "$display" -screen 0 6800x2200x24 >"$work/xvfb.log" 2>&1 &
xvfb=$!
trap 'kill "$xvfb" 2>/dev/null || true' EXIT
sleep 2
export DISPLAY=$display WGPU_BACKEND=vulkan XDG_RUNTIME_DIR="$work/xdg"
mkdir -p -m 700 "$XDG_RUNTIME_DIR"

shoot() {  # shoot BLUEPRINT SIZE PNG: the viewer's window (logical size SIZE) saved, then made small
    local raw="$work/$(basename "$3" .png)_raw.png"
    timeout 300 "$rerun" "$work/out/recording.rrd" "$work/bp/$1.rbl" --window-size "$2" \
        --screenshot-to "$raw" >"$work/viewer_$1.log" 2>&1
    convert "$raw" -resize 50% -colors 256 "PNG8:$3"
    ls -l "$3"
}

shoot full 1600x1000 "$here/recording_12_cameras.png"
shoot world 1400x1000 "$here/recording_3d_view.png"
shoot graph 900x800 "$here/recording_view_graph.png"
shoot summary 1100x750 "$here/recording_summary.png"
shoot camera 1100x950 "$here/recording_${shot_camera}_image.png"

# 4. One coverage image as calibrate wrote it.
cp "$work/out/coverage_${shot_camera}.png" "$here/coverage_${shot_camera}.png"
ls -l "$here/coverage_${shot_camera}.png"
