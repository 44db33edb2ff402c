#!/bin/bash
# Run a campaign on this machine, or on a few machines listed in a host file,
# and keep resuming it until it is complete.
#
#   jobs/local.sh configs/sweep.yaml                 # all cores of this machine
#   NP=8 HOSTS=hosts.txt jobs/local.sh configs/paper2016-example1.yaml
#
# Exit code 3 (interrupted, resumable) is what Ctrl-C or SIGTERM give; the script
# then stops too (run it again to continue). It retries only after a crash of
# the job itself (e.g. a killed rank), at most RETRIES times.

# ---- user edits here ---------------------------------------------------------
NP=${NP:-$(nproc)}                  # MPI ranks (rank 0 also evaluates when NP = 2)
HOSTS=${HOSTS:-}                    # optional host file (one host per line) for several machines
RETRIES=${RETRIES:-3}
VENV=${VENV:-}                      # a venv to activate, if any
                                    # for documented digests install it with
                                    # `pip install -c requirements.lock -e '.[test]'`
# ------------------------------------------------------------------------------

set -u
CONFIG=${1:?usage: jobs/local.sh CONFIG.yaml [extra ccm-campaign options]}
shift
[ -n "$VENV" ] && source "$VENV/bin/activate"
export NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
hostargs=()
[ -n "$HOSTS" ] && hostargs=(-f "$HOSTS")

for attempt in $(seq 0 "$RETRIES"); do
  mpirun -n "$NP" "${hostargs[@]}" ccm-campaign "$CONFIG" --resume --mpi "$@"
  code=$?
  case $code in
    0|2|3|4) exit $code ;;           # done, bad input, interrupted on purpose, circuit breaker
    # anything else (5: a rank died or hung, checkpointed) is resumed below
  esac
  echo "ccm-campaign exited with $code (attempt $attempt); resuming from the last checkpoint" >&2
done
exit $code
