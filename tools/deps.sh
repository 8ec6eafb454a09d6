#!/bin/sh
# Install the Debian packages whose proof (a command on PATH or an absolute file) is missing.
# Arguments: <proof>:<package> ... (mk/deps.mk lists them); a file proof may be a glob.
# Exit 0 when all are present.
set -u
missing=""
for pair in "$@"; do
    proof=${pair%%:*}
    pkg=${pair#*:}
    case $proof in
        /*) found=""
            for f in $proof; do [ -e "$f" ] && found=1; done   # a glob: any match will do
            [ -n "$found" ] && continue ;;
        *) command -v "$proof" >/dev/null 2>&1 && continue ;;
    esac
    case " $missing " in *" $pkg "*) ;; *) missing="$missing $pkg" ;; esac
done
missing=${missing# }
[ -z "$missing" ] && exit 0

if [ "$(id -u)" = 0 ]; then
    apt="apt-get"
elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
    apt="sudo -n apt-get"
else
    echo "make deps: missing Debian packages: $missing; install them with:" \
         "sudo apt-get update && sudo apt-get install -y --no-install-recommends $missing" >&2
    exit 1
fi
echo "make deps: installing $missing (with $apt)"
export DEBIAN_FRONTEND=noninteractive
# `update` only when the package lists do not know a package yet (a fresh machine).
if ! apt-cache show $missing >/dev/null 2>&1; then
    $apt update -q >/dev/null || { echo "make deps: '$apt update' failed" >&2; exit 1; }
fi
log=$(mktemp)
if ! $apt install -y -q --no-install-recommends $missing >"$log" 2>&1; then
    tail -20 "$log" >&2
    echo "make deps: '$apt install $missing' failed (the lines above say why)" >&2
    rm -f "$log"
    exit 1
fi
rm -f "$log"
echo "make deps: installed $missing"
