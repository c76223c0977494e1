// The Likert statements, 7 points each, all required: [[item, statement], ...] as the
// server gives them (the page's study-facts, from app/vocabulary.py).

export function buildSurvey(form, robot, statements) {
  form.replaceChildren();
  // An answered statement is no longer marked as missing.
  form.onchange = (event) => {
    const fieldset = event.target.closest("fieldset");
    if (fieldset) fieldset.classList.remove("missing");
  };
  form.dataset.items = statements.map(([item]) => item).join(" ");
  for (const [item, text] of statements) {
    const fieldset = document.createElement("fieldset");
    fieldset.dataset.item = item;
    const legend = document.createElement("legend");
    legend.textContent = text;
    fieldset.append(legend);
    const scale = document.createElement("div");
    scale.className = "scale";
    const low = document.createElement("span");
    low.className = "anchor";
    low.textContent = "Strongly disagree";
    scale.append(low);
    for (let value = 1; value <= 7; value += 1) {
      const label = document.createElement("label");
      const input = document.createElement("input");
      input.type = "radio";
      input.name = `${robot}-${item}`;
      input.value = String(value);
      label.append(input, document.createTextNode(String(value)));
      scale.append(label);
    }
    const high = document.createElement("span");
    high.className = "anchor";
    high.textContent = "Strongly agree";
    scale.append(high);
    fieldset.append(scale);
    form.append(fieldset);
  }
}

// {ratings, missing}: the chosen values, and the items still unanswered.
export function readSurvey(form) {
  const ratings = {};
  const missing = [];
  for (const item of form.dataset.items.split(" ")) {
    const chosen = form.querySelector(`fieldset[data-item="${item}"] input:checked`);
    if (chosen) ratings[item] = Number(chosen.value);
    else missing.push(item);
    form.querySelector(`fieldset[data-item="${item}"]`).classList.toggle("missing", !chosen);
  }
  return { ratings, missing };
}
