// The instructions' comprehension check: every question answered, the wrong ones marked,
// and the study's end for a participant screened out by it.

import { $, api, guard, onPress, render } from "./page.js";
import { screenedOut } from "./ending.js";

export async function instructions(step, stale) {
  const { questions, screened_out: screened } = await api.get("/api/instructions");
  if (stale()) return;
  if (screened) {
    screenedOut(screened);
    return;
  }
  const form = $("quiz");
  form.replaceChildren();
  form.onchange = (event) => {
    const fieldset = event.target.closest("fieldset");
    if (fieldset) fieldset.classList.remove("missing");
  };
  for (const question of questions) {
    const fieldset = document.createElement("fieldset");
    fieldset.dataset.question = question.id;
    const legend = document.createElement("legend");
    legend.textContent = question.text;
    fieldset.append(legend);
    for (const choice of question.choices) {
      const label = document.createElement("label");
      label.className = "choice";
      const input = document.createElement("input");
      input.type = "radio";
      input.name = question.id;
      input.value = choice;
      label.append(input, document.createTextNode(` ${choice}`));
      fieldset.append(label);
    }
    form.append(fieldset);
  }
  $("quiz-feedback").textContent = "";
  const button = $("quiz-submit");
  onPress(button, () =>
    guard(
      async () => {
        const answers = {};
        for (const question of questions) {
          const chosen = form.querySelector(`input[name="${CSS.escape(question.id)}"]:checked`);
          if (chosen) answers[question.id] = chosen.value;
        }
        if (Object.keys(answers).length < questions.length) {
          $("quiz-feedback").textContent = "Please answer every question.";
          return;
        }
        const result = await api.post("/api/instructions", { answers });
        if (result.passed) {
          render(result.step);
          return;
        }
        if (result.screened_out) {
          screenedOut(result.screened_out);
          return;
        }
        for (const fieldset of form.querySelectorAll("fieldset")) {
          fieldset.classList.toggle("missing", result.wrong.includes(fieldset.dataset.question));
        }
        $("quiz-feedback").textContent =
          "Some answers (marked) are not right. Please read the instructions again and correct them.";
      },
      { button },
    ),
  );
}
