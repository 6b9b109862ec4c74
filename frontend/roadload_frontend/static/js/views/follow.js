// Following a job whose kind has no event stream (studies, schedules): its status is read
// again every second until it ends, then the page shows its result.
import { get } from "../api.js";
import { showError } from "../ui.js";

export const ACTIVE = new Set(["queued", "running"]);
const POLL_MS = 1000;

/**
 * Show `first`, the job's status as the page loaded it; while it is active, read `path` again
 * every POLL_MS and `show` each status; once it has ended, `finish` it. Errors go to `errorBox`
 * in words of the `noun` ("study", "schedule"); a passing failure (the server restarting, say)
 * is retried, a deleted job or an ended session stops the polling. Leaving the page stops it.
 */
export async function followJob(ctx, path, noun, first, { show, finish, errorBox }) {
  if (!ACTIVE.has(first.status)) {
    await finish(first);
    return;
  }
  let timer = null;
  let stopped = false;
  const poll = async () => {
    let now;
    try {
      now = await get(path);
    } catch (err) {
      if (err.status === 404) return showError(errorBox, { message: `This ${noun} was deleted.` });
      if (err.status === 401) return showError(errorBox, { message: `Your session ended; sign in again to follow the ${noun}.` });
      showError(errorBox, err);
      if (!stopped) timer = setTimeout(poll, POLL_MS);
      return;
    }
    if (stopped) return;
    showError(errorBox, null);
    show(now);
    if (ACTIVE.has(now.status)) timer = setTimeout(poll, POLL_MS);
    else await finish(now);
  };
  timer = setTimeout(poll, POLL_MS);
  ctx.onLeave(() => {
    stopped = true;
    clearTimeout(timer);
  });
}
