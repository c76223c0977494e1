// The table-clearing game with the robot: the participant picks an object each round, the
// robot takes one it can reach, and the team's score counts as the server's reward does.

import { GameBoard } from "../game.js";
import { $, FACTS, api, demonstrations, guard, onPress, resync, root, state } from "./page.js";

const OBJECT_POINTS = FACTS.game.object_reward;
const ROUND_POINTS = -FACTS.game.round_penalty;

export async function collaboration(step, stale) {
  const robot = step.robot;
  const [demos, game] = await Promise.all([
    demonstrations(robot),
    api.get(`/api/robots/${robot}/game`),
  ]);
  if (stale()) return;
  const status = $("game-status");
  const next = $("game-next");
  const total = game.objects.length;
  next.hidden = true;
  // The team's running score, as the server's reward counts it at the end.
  const score = (remaining, rounds) => {
    const cleared = total - remaining;
    const points = OBJECT_POINTS * cleared + ROUND_POINTS * rounds;
    $("game-score").textContent =
      `Team score: ${points} (${cleared} object${cleared === 1 ? "" : "s"} × ${OBJECT_POINTS}, ` +
      `${rounds} round${rounds === 1 ? "" : "s"} × −${FACTS.game.round_penalty})`;
  };
  const finished = (rounds, reward) => {
    status.textContent = `The table is clear after ${rounds} round${rounds === 1 ? "" : "s"}. Team reward: ${reward} points.`;
    next.hidden = false;
    root.dataset.gameDone = "1";
    onPress(next, () => guard(resync, { button: next }));
  };
  const prompt = (round) => {
    status.textContent = `Round ${round}: click the object you want to take.`;
  };
  const pick = (objectId) => {
    board.enabled = false;
    guard(async () => {
      try {
        const answer = await api.post(`/api/robots/${robot}/game/moves`, { object_id: objectId });
        if (stale()) return;
        status.textContent = "You take your object…";
        await board.animatePick(answer.human, "human");
        if (answer.robot) {
          status.textContent = "The robot reaches for an object it can reach…";
          await board.animatePick(answer.robot, "robot");
        } else {
          status.textContent = "The robot cannot reach any object that is left; it waits.";
        }
        if (stale()) return;
        score(answer.remaining.length, answer.round);
        if (answer.done) {
          finished(answer.round, answer.reward);
        } else {
          board.enabled = true;
          prompt(answer.round + 1);
        }
      } catch (error) {
        board.enabled = true;
        throw error;
      }
    });
  };
  const board = new GameBoard($("game-canvas"), demos.robot, demos.demos, game, pick);
  state.active = board;
  delete root.dataset.gameDone;
  score(game.remaining.length, game.round);
  if (game.done) finished(game.round, game.reward);
  else prompt(game.round + 1);
}
