#!/bin/bash
# SLURM template for a ccm-campaign run across nodes.
#
#   sbatch jobs/slurm.sh                      # submit
#   sbatch jobs/slurm.sh                      # resubmit after a time-out: --resume continues
#
# Rank 0 is the master (it reads the config and writes the store); every other
# rank evaluates. SLURM sends SIGTERM shortly before the wall-time kill: the
# master then checkpoints and exits with code 3 ("interrupted, resumable"), and
# resubmitting this same script continues the campaign from the store.

# ---- user edits here ---------------------------------------------------------
#SBATCH --job-name=ccm-campaign
#SBATCH --account=<myproject>
#SBATCH --partition=<partition>
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=32          # one rank per core
#SBATCH --cpus-per-task=1
#SBATCH --time=12:00:00
#SBATCH --signal=TERM@120             # SIGTERM 2 minutes before the limit
#SBATCH --output=ccm-campaign-%j.log
#SBATCH --dependency=singleton        # never two jobs of this name at once (the run lock would refuse the second)
CONFIG=configs/paper2016-example1.yaml
VENV=$HOME/ccm-campaign/venv          # where `pip install -c requirements.lock -e .` was run
                                      # (the lock: the versions of the documented digests)
WORKDIR=$HOME/ccm-campaign            # the checkout; the store lands in results/
# ------------------------------------------------------------------------------

set -u
cd "$WORKDIR"
source "$VENV/bin/activate"
# One compute thread per rank (ccm-campaign also sets these itself).
export NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1

# Which MPI library and launcher the ranks use (should be the site's, see docs/scaling.md).
srun --ntasks=1 ccm-campaign mpi-info
# srun starts the ranks; use `mpirun -n "$SLURM_NTASKS"` instead if your site's MPI wants it.
# --mpi: do not rely on launcher detection. --lock-wait: after a node failure the store's
# run lock names the master on the failed node; its lease (5 min by default, renewed at
# every checkpoint) lapses and this job then takes the lock over, saying so on stderr. A
# late original that still renews its lease keeps the lock, and this job exits with code 2
# instead of writing beside it (docs/store.md, "Run lock"). Never --force-unlock here.
srun ccm-campaign "$CONFIG" --resume --mpi --lock-wait 900
code=$?
case $code in
  0) echo "campaign complete: ccm-campaign report <store>" ;;
  2) echo "bad input, or another run still holds the store's run lock (see the message above)" ;;
  3) echo "interrupted and checkpointed: resubmit this script to continue" ;;
  4) echo "circuit breaker: almost every step of a chain failed; check the scene and targets" ;;
  5) echo "a worker rank died or hung; checkpointed: resubmit this script to continue" ;;
  6) echo "another run took the store's run lock over; this run stopped without writing" ;;
  *) echo "ccm-campaign failed with exit code $code" ;;
esac
exit $code
