// The estimate and the probes: the participant marks the query points the robot can reach
// on a board that draws the demonstrations seen so far.

import { EstimateBoard } from "../estimate.js";
import { browserStorage } from "../storage.js";
import {
  $,
  api,
  demonstrations,
  guard,
  hideError,
  onPress,
  render,
  state,
  storageKey,
} from "./page.js";

// The estimate, and a probe (the same board, between two demonstrations: the board
// draws the demonstrations seen so far, fetched again since a probe's come one by one).
export async function estimate(step, stale) {
  return markPoints(step, stale, "estimate");
}

export async function probe(step, stale) {
  return markPoints(step, stale, "probe");
}

// The marks of the estimate or probe on screen, kept in this browser until the server has
// acknowledged the answer, so a reload or the back button finds them again. One entry per
// participant, for the step it was made on: another step's marks are not restored.
const marksKey = () => `${storageKey()}:marks`;

function keptMarks(step, kind) {
  try {
    const kept = JSON.parse(browserStorage.get(marksKey()) || "null");
    if (kept && kept.index === step.index && kept.kind === kind && Array.isArray(kept.selected)) {
      return kept.selected.filter((index) => Number.isInteger(index));
    }
  } catch {
    // Unreadable: nothing to restore.
  }
  return [];
}

function keepMarks(step, kind, selected) {
  browserStorage.set(marksKey(), JSON.stringify({ index: step.index, kind, selected }));
}

async function markPoints(step, stale, kind) {
  const robot = step.robot;
  const count = $(`${kind}-count`);
  const button = $(`${kind}-submit`);
  const empty = $(`${kind}-empty`);
  const back = $(`${kind}-empty-back`);
  const confirm = $(`${kind}-empty-confirm`);
  const canvas = $(`${kind}-canvas`);
  // The board before (the previous probe's, the previous robot's) is not submitted again
  // as this one while this one comes, or when it could not be fetched.
  button.onclick = null;
  confirm.onclick = null;
  count.textContent = "";
  const closeConfirm = () => {
    empty.hidden = true;
    button.hidden = false;
  };
  closeConfirm();
  const [demos, queries] = await Promise.all([
    demonstrations(robot, kind === "probe"),
    api.get(`/api/robots/${robot}/queries`),
  ]);
  if (stale()) return;
  const describe = (selection) => {
    count.textContent = `${selection.length} of ${queries.points.length} points selected.`;
  };
  const board = new EstimateBoard(canvas, demos.robot, demos.demos, queries.points, (selection) => {
    if (!empty.hidden) closeConfirm();
    keepMarks(step, kind, selection);
    describe(selection);
  });
  state.active = board;
  board.restore(keptMarks(step, kind));
  describe(board.selection());

  const send = (selected) =>
    guard(
      async () => {
        // A probe's answer comes once the next demonstration is planned (or has fallen back).
        if (kind === "probe") count.textContent = "Preparing the next demonstration…";
        let result;
        try {
          result = await api.post(`/api/robots/${robot}/${kind}`, { selected });
        } catch (error) {
          if (!stale()) describe(selected);
          throw error;
        }
        browserStorage.remove(marksKey());
        render(result.step);
      },
      { button: selected.length ? button : confirm },
    );

  // An empty answer is a choice of its own: the focus goes to the way back, so a second
  // Space or Enter (or click where the button was) does not submit it.
  onPress(button, () => {
    const selected = board.selection();
    if (selected.length) {
      send(selected);
      return;
    }
    hideError();
    button.hidden = true;
    empty.hidden = false;
    back.focus();
  });
  onPress(back, () => {
    closeConfirm();
    canvas.focus();
  });
  onPress(confirm, () => {
    if (!board.selection().length) send([]);
  });
}
