#include "hmq_config.h"

#include <string.h>

#include "hmq_error.h"

#if defined(__GNUC__)
#define HMQ_OWN_FRAME __attribute__((noinline))
#else
#define HMQ_OWN_FRAME
#endif

/* sigma and rank of A; out of line so that its SVD (about 900 bytes) is not on the
 * stack while hmq_fframe_compute() runs its own (the commit's worst case, app task) */
HMQ_OWN_FRAME static int rank_of_A(struct hmq_config *out) {
  struct hmq_svd svd;
  int err = hmq_svd(out->s.A, 6, out->s.n_rotors, &svd);
  if (err) return err;
  for (int i = 0; i < 6; i++) out->sigma[i] = svd.sigma[i];
  out->rank = (uint8_t)hmq_svd_rank(&svd, HMQ_RANK_TOL);
  return out->rank < 4 ? HMQ_ERR_RANK : HMQ_OK;
}

int hmq_config_build(const struct hmq_structure_spec *spec, struct hmq_config *out, int *bad_module) {
  struct hmq_alloc_work scratch; /* host callers have the stack; the module runtime passes its own */
  return hmq_config_build_in(spec, out, bad_module, &scratch);
}

int hmq_config_build_in(const struct hmq_structure_spec *spec, struct hmq_config *out, int *bad_module,
                        struct hmq_alloc_work *scratch) {
  if (!out || !scratch) return HMQ_ERR_NULL;
  memset(out, 0, sizeof(*out));
  int err = hmq_structure_build(spec, &out->s, bad_module);
  if (!err) err = hmq_fframe_compute(spec, &out->s, &out->f);
  if (!err) err = rank_of_A(out);
  if (!err) {
    out->dof = out->rank;
    err = hmq_alloc_build(&out->s, out->f.R_SF, out->dof, &out->alloc);
  }
  if (err) {
    memset(out, 0, sizeof(*out));
    return err;
  }
  hmq_alloc_hover(&out->s, out->f.R_SF, &out->alloc, scratch, &out->hover);
  out->valid = true;
  return HMQ_OK;
}
