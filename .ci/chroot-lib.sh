# Shared by .ci/fresh-machine and .ci/real-blender: a Debian root made with debootstrap, this
# machine's pip configuration inside it, bind mounts undone on exit. Source it after setting
#   ROOT (the root's folder), KEEP_ROOT (1: keep the root afterwards), HOST_PY (python for pip config)
# and defining say / die.

# the Debian mirror this machine's apt uses (deb822 .sources first, then sources.list)
find_mirror() {
  local m
  m=$(sed -n 's/^URIs: *\([^ ]*\).*/\1/p' /etc/apt/sources.list.d/*.sources 2>/dev/null | grep -v security | head -n1 || true)
  [ -n "$m" ] || m=$(awk '$1 == "deb" && $0 !~ /security/ {for (i = 2; i <= NF; i++) if ($i ~ /^[a-z]+:\/\//) {print $i; exit}}' /etc/apt/sources.list 2>/dev/null || true)
  echo "${m:-http://deb.debian.org/debian}"
}

need_debootstrap() {
  if ! command -v debootstrap >/dev/null; then
    say "installing debootstrap"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq debootstrap >/dev/null
  fi
}

MOUNTS=()
cleanup() {
  local i
  for ((i = ${#MOUNTS[@]} - 1; i >= 0; i--)); do umount -l "${MOUNTS[i]}" 2>/dev/null || true; done
  if [ "${KEEP_ROOT:-0}" != 1 ] && [ -d "$ROOT" ]; then
    # never delete through a mount that is still there
    if ! grep -q " $ROOT/" /proc/mounts; then rm -rf "$ROOT"; fi
  fi
}
trap cleanup EXIT

bind() {  # bind SRC [ro]: mount SRC at the same path inside the root
  local src=$1 dst="$ROOT$1"
  if [ -d "$src" ]; then mkdir -p "$dst"; else mkdir -p "$(dirname "$dst")"; : > "$dst"; fi
  mount --bind "$src" "$dst"
  MOUNTS+=("$dst")
  if [ "${2:-}" = ro ]; then mount -o remount,bind,ro "$dst"; fi
}

unmount_stale() {  # mounts a killed earlier run left inside $ROOT
  local m
  for m in $(grep -o " $ROOT/[^ ]*" /proc/mounts | sort -r); do umount -l "$m" || true; done
}

# this machine's pip configuration and the local paths it names, into the root; fills PIP_ENV
pip_config_into_root() {
  local f p files paths kv
  files=$("$HOST_PY" -m pip config debug 2>/dev/null | sed -n 's/^ *\(\/[^,]*\), exists: True$/\1/p' || true)
  for f in $files; do mkdir -p "$ROOT$(dirname "$f")"; cp "$f" "$ROOT$f"; done
  paths=$({ "$HOST_PY" -m pip config list 2>/dev/null | sed "s/^[^=]*='\(.*\)'$/\1/"; env | sed -n 's/^PIP_[A-Z_]*=//p'; } \
    | tr ' ' '\n' | sed 's#^file://##' | grep '^/' | sort -u || true)
  for p in $paths; do
    [ -e "$p" ] || continue
    # a file (constraints, the CA bundle pip is told to trust) is copied over the root's own
    if [ -f "$p" ]; then mkdir -p "$ROOT$(dirname "$p")"; cp "$p" "$ROOT$p"; continue; fi
    # an index URL names .../simple: bind its parent, whose files/ the index points into
    case "$p" in */simple|*/simple/) p=$(dirname "${p%/}") ;; esac
    grep -q " $ROOT$p " /proc/mounts || bind "$p" ro
  done
  PIP_ENV=()
  while IFS= read -r kv; do PIP_ENV+=("$kv"); done < <(env | grep '^PIP_' || true)
}

mount_system() {
  mount -t proc proc "$ROOT/proc"; MOUNTS+=("$ROOT/proc")
  bind /dev; bind /dev/pts; bind /dev/shm; bind /sys ro
}
