// The questions: the Likert ratings of each robot (the server's statements) and the
// optional demographics at the end.

import { buildSurvey, readSurvey } from "../survey.js";
import { $, FACTS, guard, onPress, render, showError, api } from "./page.js";

export async function survey(step) {
  const robot = step.robot;
  const form = $("survey-form");
  buildSurvey(form, robot, FACTS.likert);
  $("survey-feedback").textContent = "";
  const button = $("survey-submit");
  onPress(button, () =>
    guard(
      async () => {
        const { ratings, missing } = readSurvey(form);
        if (missing.length) {
          $("survey-feedback").textContent = "Please rate every statement (marked).";
          return;
        }
        const result = await api.post(`/api/robots/${robot}/survey`, { ratings });
        render(result.step);
      },
      { button },
    ),
  );
}

export async function demographics() {
  const gender = $("gender");
  gender.onchange = () => {
    $("gender-self-label").hidden = gender.value !== "self-described";
  };
  const button = $("demographics-submit");
  onPress(button, () =>
    guard(
      async () => {
        const ageText = $("age").value.trim();
        const age = ageText === "" ? null : Number(ageText);
        if (age !== null && (!Number.isInteger(age) || age < 0 || age > 130)) {
          showError("Please enter your age as a whole number, or leave it empty.", null, null);
          return;
        }
        let genderValue = gender.value || null;
        if (genderValue === "self-described") genderValue = $("gender-self").value.trim() || null;
        const feedback = $("feedback").value.trim() || null;
        const result = await api.post("/api/demographics", { age, gender: genderValue, feedback });
        render(result.step);
      },
      { button },
    ),
  );
}
