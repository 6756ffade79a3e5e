#!/bin/sh
# The image's entry point: one image, every role (see docs/docker.md).
#
#   entrypoint simulator [EXTRA vtav sim ARGS]        the physics, real time, until stopped
#   entrypoint autopilot [EXTRA vtav autopilot ARGS]  the autopilot, real time, zenoh + MAVLink GCS link; its
#                                                     --rate, --kinematics and --home are the scenario's, as the
#                                                     simulator reads them (vtav sim --print-run-settings)
#   entrypoint secrets [rotate]                       the zenoh secrets in $VTAV_SECRETS_DIR: made when there are
#                                                     none, kept otherwise; `rotate` replaces them all (a new CA)
#   entrypoint gcs COMMAND [ARGS]                     `vtav gcs COMMAND --connect $VTAV_GCS_CONNECT ...` with the
#                                                     operator credential of $VTAV_ZENOH_SECRETS
#   entrypoint healthcheck simulator|autopilot        exit 0 when that role is healthy (compose healthcheck)
#   entrypoint COMMAND [ARGS]                         anything else: run it (`vtav ...`, `bash`, `python`)
#
# Configuration, all optional (defaults in brackets):
#   VTAV_SCENARIO [hover]        scenario name or a TOML file (mount it, e.g. under /data)
#   VTAV_INSTANCE [0]            pair index: ports 4560/7447/14550 + index, MAVLink system id 1 + index
#   VTAV_VEHICLE_ID [v<index>]   the vehicle's zenoh id (the autopilot's, and its simulator's fault keys)
#   VTAV_SIM_ZENOH [off]         the simulator's zenoh: the autopilot's TLS endpoint (faults at run time), or off
#   VTAV_SIM_HOST [simulator]    where the autopilot finds its simulator (a compose service name)
#   VTAV_GCS_HOST [host.docker.internal]  where the autopilot sends MAVLink (QGroundControl's machine)
#   VTAV_GCS_LINK [udpout:$VTAV_GCS_HOST:14550+index]  the whole MAVLink GCS link, or "off"
#   VTAV_GCS_CONNECT [tls/autopilot:7447+index]  the zenoh endpoint `gcs` commands connect to
#   VTAV_SECRETS_DIR [/secrets]  the zenoh secrets (TLS, user/password, access control; docs/security.md): the
#                                autopilot listens with them and signs its MAVLink GCS link with their
#                                mavlink-signing.txt, the `secrets` role makes them there
#   VTAV_SECRETS_HOSTS [autopilot]  "NAME NAME": the names ground stations connect to, besides 127.0.0.1
#                                and localhost (the vehicle's certificate names them)
#   VTAV_ZENOH_SECRETS [$VTAV_SECRETS_DIR], VTAV_ZENOH_ROLE [operator]  the credential of `gcs` commands
#   VTAV_PARAMS_FILE [/data/params/<scenario>.json]  parameters set at run time persist here (JSON);
#                                one file per scenario, so another scenario starts from its own values
#   VTAV_PARAMS []               "NAME=VALUE NAME=VALUE": set at every start (wins over the saved ones)
#   VTAV_LOGS [on]               "off": no flight logs
#   VTAV_LOG_DIR [/data/logs]    logs go to <dir>/<simulator|autopilot>/<UTC start time>/
#   VTAV_LOG_MAX_MB [1024]       cap on the whole of VTAV_LOG_DIR (both roles, every start): the oldest sealed
#                                segments are removed first; 0: no cap
#   VTAV_LOG_RATE_HZ []          log the steps at most this often, every event kept (default: every step)
#   VTAV_SIM_ARGS, VTAV_AUTOPILOT_ARGS []  more arguments for `vtav sim` / `vtav autopilot`
#   VTAV_HEALTH_FILE [/tmp/vtav-autopilot-health.json], VTAV_HEALTH_MAX_AGE [3]
set -eu

inst="${VTAV_INSTANCE:-0}"
case "$inst" in ''|*[!0-9]*) echo "entrypoint: VTAV_INSTANCE must be a number 0..99, got '$inst'" >&2; exit 2;; esac
sim_port=$((4560 + inst))
zenoh_port=$((7447 + inst))
gcs_port=$((14550 + inst))
scenario="${VTAV_SCENARIO:-hover}"
data="${VTAV_DATA:-/data}"
health="${VTAV_HEALTH_FILE:-/tmp/vtav-autopilot-health.json}"
secrets="${VTAV_SECRETS_DIR:-/secrets}"
params_file="${VTAV_PARAMS_FILE:-$data/params/$(basename "$scenario" .toml).json}"

logs_on() {
    case "${VTAV_LOGS:-on}" in off|OFF|0|no|false) return 1;; esac
    return 0
}

log_dir() {  # $1: simulator|autopilot -> a new folder for this start
    d="${VTAV_LOG_DIR:-$data/logs}/$1/$(date -u +%Y%m%dT%H%M%SZ)"
    mkdir -p "$d"
    echo "$d"
}

log_args() {  # $1: simulator|autopilot -> its log options: a new folder, the cap on the logs' root, the rate
    echo "--log-dir $(log_dir "$1") --log-cap-dir ${VTAV_LOG_DIR:-$data/logs} --log-max-mb ${VTAV_LOG_MAX_MB:-1024}" \
        "${VTAV_LOG_RATE_HZ:+--log-rate-hz $VTAV_LOG_RATE_HZ}"
}

has_connect() {
    for a in "$@"; do
        case "$a" in --connect|--connect=*) return 0;; esac
    done
    return 1
}

role="${1:-}"
[ $# -gt 0 ] && shift
case "$role" in
simulator|sim)
    # shellcheck disable=SC2086  # VTAV_SIM_ARGS is split into words on purpose
    set -- vtav sim --scenario "$scenario" --mode realtime --duration 0 --instance "$inst" \
        --listen "udpin:0.0.0.0:$sim_port" --hold-on-new-session ${VTAV_SIM_ARGS:-} "$@"
    # shellcheck disable=SC2046  # the options are split into words on purpose
    if logs_on; then set -- "$@" $(log_args simulator); fi
    case "${VTAV_SIM_ZENOH:-off}" in
    off) ;;
    *) set -- "$@" --zenoh "$VTAV_SIM_ZENOH" --zenoh-secrets "$secrets" --vehicle-id "${VTAV_VEHICLE_ID:-v$inst}" \
           --zenoh-wait 3600;;
    esac
    echo "entrypoint: $*"
    exec "$@"
    ;;
autopilot)
    # the control rate and the kinematics the simulator of this scenario runs with (a bad scenario stops here)
    if ! run_settings=$(vtav sim --scenario "$scenario" --print-run-settings); then
        echo "entrypoint: the scenario '$scenario' was refused (above)" >&2
        exit 2
    fi
    mkdir -p "$(dirname "$params_file")"
    extra=""
    for p in ${VTAV_PARAMS:-}; do extra="$extra --param $p"; done
    # zenoh on the container's interfaces, secure: TLS with client certificates, user/password and access
    # control by role, with the secrets the `secrets` service made (never a plain listener: no --insecure)
    # shellcheck disable=SC2086
    set -- vtav autopilot --scenario "$scenario" --mode realtime --instance "$inst" \
        --connect "udpout:${VTAV_SIM_HOST:-simulator}:$sim_port" \
        --zenoh "tls/0.0.0.0:$zenoh_port" --zenoh-secrets "$secrets" \
        --gcs-link "${VTAV_GCS_LINK:-udpout:${VTAV_GCS_HOST:-host.docker.internal}:$gcs_port}" \
        --vehicle-id "${VTAV_VEHICLE_ID:-v$inst}" \
        --params-file "$params_file" \
        --health-file "$health" $run_settings $extra ${VTAV_AUTOPILOT_ARGS:-} "$@"
    # shellcheck disable=SC2046
    if logs_on; then set -- "$@" $(log_args autopilot); fi
    rm -f "$health"
    echo "entrypoint: $*"
    exec "$@"
    ;;
secrets)
    rotate=""
    case "${1:-}" in
    rotate) rotate="--rotate"; shift;;
    '') ;;
    *) echo "entrypoint: secrets [rotate], got '$1'" >&2; exit 2;;
    esac
    hosts=""
    for h in ${VTAV_SECRETS_HOSTS:-autopilot}; do hosts="$hosts --host $h"; done
    # shellcheck disable=SC2086
    exec python -m vtav.runner.secrets "$secrets" $hosts $rotate
    ;;
gcs)
    VTAV_ZENOH_SECRETS="${VTAV_ZENOH_SECRETS:-$secrets}"  # the operator's credential (VTAV_ZENOH_ROLE: another)
    export VTAV_ZENOH_SECRETS
    if has_connect "$@"; then
        exec vtav gcs "$@"
    fi
    # --connect first: `vtav gcs` takes it before the command, and every subcommand keeps it
    exec vtav gcs --connect "${VTAV_GCS_CONNECT:-tls/autopilot:$zenoh_port}" "$@"
    ;;
healthcheck)
    case "${1:-}" in
    autopilot)
        exec python -m autopilot.health "$health" --max-age "${VTAV_HEALTH_MAX_AGE:-3}"
        ;;
    simulator|sim)
        # the simulator has bound its UDP port (the autopilot's check says whether it steps)
        hex=$(printf '%04X' "$sim_port")
        if grep -q "^ *[0-9]*: [0-9A-F]*:$hex " /proc/net/udp /proc/net/udp6 2>/dev/null; then
            echo "ok: udp port $sim_port bound"; exit 0
        fi
        echo "udp port $sim_port not bound"; exit 1
        ;;
    *)
        echo "entrypoint: healthcheck simulator|autopilot" >&2; exit 2
        ;;
    esac
    ;;
'')
    echo "entrypoint: give a role (simulator, autopilot, secrets, gcs, healthcheck) or a command" >&2
    exit 2
    ;;
*)
    exec "$role" "$@"
    ;;
esac
