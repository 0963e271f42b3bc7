#!/usr/bin/env bash
# Build ArduCopter SITL (upstream 90700977c553) outside the project's repository, from git snapshots of
# ArduPilot and its submodules (waf, mavlink + pymavlink, littlefs, lwip, DroneCAN's DSDL, dronecan_dsdlc,
# libcanard, pydronecan) under $MIRRORS/<owner>+<name>/repo. A few large blobs a snapshot may lack (ARM
# libraries, pictures, test logs: nothing a SITL build needs) are left out. ~8 min on 2 cores; then
#   ARDUPILOT_SITL=$OUT/ardupilot/build/sitl/bin/arducopter
#   $ARDUPILOT_SITL --model quad --serial0 tcp:0 --defaults $OUT/ardupilot/Tools/autotest/default_params/copter.parm
# serves MAVLink on tcp 127.0.0.1:5760 without waiting for a client.
set -euo pipefail
M=${MIRRORS:-/work/.mirror}       # the public snapshots, one git directory each (owner+name/repo)
OUT=${OUT:-/work/ardupilot-build}   # outside the project: sources, build venv and binary go here
SRC=$OUT/ardupilot
REV=90700977c5
AP=$M/blitzy-public-samples+ardupilot-blitzy/repo

extract() {   # extract REPO COMMIT DEST, leaving out blobs the mirror lacks
  local repo=$1 commit=$2 dest=$3
  git -C "$repo" cat-file -e "$commit^{commit}" 2>/dev/null || { echo "$dest: $commit not in $repo, using HEAD" >&2; commit=HEAD; }
  mapfile -t missing < <(git -C "$repo" ls-tree -r "$commit" | awk '$2=="blob"{print $3" "$4}' \
    | git -C "$repo" cat-file --batch-check='%(objectname) %(objecttype) %(rest)' 2>/dev/null | awk '$2=="missing"{print $1}')
  local excludes=()
  if [ ${#missing[@]} -gt 0 ]; then
    mapfile -t excludes < <(git -C "$repo" ls-tree -r "$commit" | awk '$2=="blob"{print $3" "$4}' \
      | grep -F -f <(printf '%s\n' "${missing[@]}") | awk '{print ":(exclude)"$2}')
  fi
  mkdir -p "$dest"
  git -C "$repo" archive "$commit" -- . "${excludes[@]}" | tar -x -C "$dest"
}
gitlink() { git -C "$1" ls-tree "$2" "$3" | awk '{print $3}'; }

rm -rf "$SRC" && mkdir -p "$SRC"
extract "$AP" $REV "$SRC"
declare -A SUB=([modules/waf]=ArduPilot+waf [modules/mavlink]=ArduPilot+mavlink [modules/littlefs]=ArduPilot+littlefs
  [modules/lwip]=ArduPilot+lwip [modules/DroneCAN/DSDL]=dronecan+DSDL [modules/DroneCAN/dronecan_dsdlc]=dronecan+dronecan_dsdlc
  [modules/DroneCAN/libcanard]=dronecan+libcanard [modules/DroneCAN/pydronecan]=dronecan+pydronecan)
for path in "${!SUB[@]}"; do
  extract "$M/${SUB[$path]}/repo" "$(gitlink "$AP" $REV "$path")" "$SRC/$path"
done
# modules/mavlink's own submodule
extract "$M/ArduPilot+pymavlink/repo" "$(gitlink "$M/ArduPilot+mavlink/repo" "$(gitlink "$AP" $REV modules/mavlink)" pymavlink)" \
  "$SRC/modules/mavlink/pymavlink"
# waf wants a git repository for the version string
(cd "$SRC" && git init -q && git add -A >/dev/null 2>&1 && git -c user.email=b@l -c user.name=build commit -qm "snapshot $REV")
# python for the build: empy 3.3.4, future, pexpect, lxml
[ -x $OUT/venv/bin/python ] || { python3 -m venv $OUT/venv &&
  $OUT/venv/bin/pip install -q "empy==3.3.4" future pexpect lxml; }
export PATH=$OUT/venv/bin:$PATH
cd "$SRC" && ./waf configure --board sitl --no-submodule-update
# gcc 12 needs -Wno-unused-variable for littlefs
CXXFLAGS=-Wno-unused-variable CFLAGS=-Wno-unused-variable ./waf copter -j2
ls -l "$SRC/build/sitl/bin/arducopter"
